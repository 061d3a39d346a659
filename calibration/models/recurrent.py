"""The LSTMs' recurrence (VLSTM, SLSTM) as one autograd node with a hand-written backward.

Both originals run an ``LSTMCell`` step by step: first over the observed displacements
(teacher forced), then over the horizon, feeding back each step's predicted mean displacement
``y = W_o[:2] h + b_o[:2]`` through the input embedding ``e = dropout(relu(W_e y + b_e))``;
SLSTM also pools its neighbours' hidden states on a social grid rebuilt every step from the
current positions (the last observed ones plus the fed-back displacements). Autograd on that
loop records some 30 small ops per step. Here the forward runs unrecorded into preallocated
buffers, and the backward is the LSTM's back-propagation through time written out: the
gate derivatives of all steps are computed at once, the loop over steps keeps only the
recursion (two or three matrix products a step), and every weight gradient is one matrix
product over all steps. The arithmetic is the original's, regrouped: the products with the
previous hidden state (LSTM gates, predicted displacement) are one ``addmm``; SLSTM's pooled
embedding ``W_t · pool(h)`` is ``onehot @ (h W_s)``, with ``W_s`` the tensor embedding's
weight regrouped per grid cell, so the 2048-wide social tensor is never built. No gradient
flows through the grid cells (piecewise constant in the positions), as in the original.

Shapes: R rows (pedestrian slots), H hidden, E embedding, T_e observed steps, T_d fed-back
steps, T = T_e + T_d; with the social grid R = B · N (scenes × slots) and G² cells.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class Social:
    """SLSTM's pooling. ``grid(pos [B, N, 2]) -> onehot [B, N, N · G²]`` is 1 where slot j
    lies in cell c of slot i's grid (column j · G² + c); ``observed [T_e, B, N, N · G²]`` are
    the observed steps' grids and ``pos [B, N, 2]`` the last observed positions."""

    grid: Callable[[Tensor], Tensor]
    observed: Tensor
    pos: Tensor


def dropout_mask(p: float, training: bool, *shape: int, like: Tensor) -> Tensor | None:
    """Inverted-dropout multipliers (0 or 1 / (1 − p), as ``nn.Dropout`` applies them), or
    None when dropout is off."""
    if not training or p == 0:
        return None
    keep = torch.rand(*shape, dtype=like.dtype, device=like.device) >= p
    return keep.to(like.dtype) / (1 - p)


def _run(ctx, gx, w_h, b_h, w_e, b_e, w_in, w_s, b_s, w_sin, m_in, m_s, n_fed, social):
    """The cell steps; with ``ctx`` (an autograd context) it keeps what backward needs."""
    n_obs, rows, four = gx.shape
    hid, emb, steps = four // 4, w_in.shape[1], n_obs + n_fed
    hs, cs = gx.new_zeros(steps + 1, rows, hid), gx.new_zeros(steps + 1, rows, hid)
    act = gx.new_empty(steps, rows, four)
    pre_in, es = gx.new_empty(n_fed, rows, emb), gx.new_empty(n_fed, rows, emb)
    pre_s, ss, onehots = gx.new_empty(steps, rows, emb), gx.new_empty(steps, rows, emb), []
    pos = None if social is None else social.pos
    w_ht, w_et, w_int = w_h.t(), w_e.t(), w_in.t()
    for t in range(steps):
        h = hs[t]
        z = torch.addmm(b_h, h, w_ht) if t else b_h.expand(rows, -1)
        if t < n_obs:
            gates = z[:, :four] + gx[t]
        else:
            k = t - n_obs
            y = z[:, four:]
            e = torch.clamp_min(torch.addmm(b_e, y, w_et, out=pre_in[k]), 0, out=es[k])
            if m_in is not None:
                e.mul_(m_in[k])
            gates = torch.addmm(z[:, :four], e, w_int)
            if social is not None:
                pos = pos + y.view_as(pos)
        if social is not None:
            onehot = social.observed[t] if t < n_obs else social.grid(pos)
            onehots.append(onehot)
            b = onehot.shape[0]
            pooled = (h @ w_s.t()).view(b, -1, emb)  # [B, N · G², E]
            s_pre = torch.baddbmm(b_s, onehot, pooled, out=pre_s[t].view(b, -1, emb))
            s = torch.clamp_min(s_pre.view(rows, emb), 0, out=ss[t])
            if m_s is not None:
                s.mul_(m_s[t])
            gates = torch.addmm(gates, s, w_sin.t())
        a_t = act[t]
        torch.sigmoid(gates, out=a_t)
        i, f, g, o = a_t.chunk(4, 1)
        torch.tanh(gates[:, 2 * hid : 3 * hid], out=g)
        c = torch.addcmul(f * cs[t], i, g, out=cs[t + 1])
        torch.mul(o, torch.tanh(c), out=hs[t + 1])
    if ctx is not None:
        ctx.save_for_backward(w_h, b_h, w_e, w_in, w_s, w_sin, m_in, m_s)
        ctx.keep = (hs, cs, act, pre_in, es, pre_s, ss, onehots)
        ctx.n_obs, ctx.social = n_obs, social is not None
    return hs[1:]


def _relu_mult(pre: Tensor, mask: Tensor | None) -> Tensor:
    """∂ dropout(relu(pre)) / ∂ pre, elementwise."""
    mult = (pre > 0).to(pre.dtype)
    return mult if mask is None else mult.mul_(mask)


class Recurrence(torch.autograd.Function):
    """Hidden states ``[T, R, H]`` after every cell step, from zero initial states.

    Inputs: ``gx [T_e, R, 4H]`` the observed steps' input-to-gates products (no bias);
    ``w_h [4H + 2, H]``, ``b_h`` the LSTM's hidden-to-gates weight above ``W_o[:2]`` and the
    summed gate biases above ``b_o[:2]``; ``w_e [E, 2]``, ``b_e`` the input embedding;
    ``w_in [4H, E]`` its block of the LSTM's input weight; SLSTM's tensor embedding
    ``w_s [G² · E, H]`` (weight regrouped per cell), ``b_s [E]`` and its block
    ``w_sin [4H, E]`` of the LSTM's input weight (None for VLSTM); dropout multipliers
    ``m_in [T_d, R, E]`` (fed-back embeddings), ``m_s [T, R, E]`` (pooled) or None;
    ``n_fed`` = T_d; ``social``: :class:`Social` or None.
    """

    @staticmethod
    def forward(ctx, *inputs):
        return _run(ctx, *inputs)

    @staticmethod
    def backward(ctx, grad):
        w_h, b_h, w_e, w_in, w_s, w_sin, m_in, m_s = ctx.saved_tensors
        hs, cs, act, pre_in, es, pre_s, ss, onehots = ctx.keep
        n_obs, social = ctx.n_obs, ctx.social
        steps, rows, hid = grad.shape
        four, emb = 4 * hid, w_in.shape[1]
        # Gate derivatives of all steps at once: dgate = coef · (dc, dc, dc, dh).
        i, f, g, o = act.chunk(4, 2)
        tc = torch.tanh(cs[1:])
        kc = o * (1 - tc * tc)  # ∂h/∂c
        coef = torch.stack(
            (g * i * (1 - i), cs[:-1] * f * (1 - f), i * (1 - g * g), tc * o * (1 - o)), 2
        )  # [T, R, 4, H]
        mult_in = _relu_mult(pre_in, m_in)
        w_hh = w_h[:four]
        w_fb = w_e @ w_h[four:]  # da ↦ its share of dh, through y
        # One product per step for every input-side gradient of the gates: [e | s | h].
        w_cat = torch.cat((w_in, w_sin, w_hh), 1) if social else torch.cat((w_in, w_hh), 1)
        if social:
            mult_s = _relu_mult(pre_s, m_s)
            ds, dp = grad.new_empty(steps, rows, emb), grad.new_empty(steps, rows, w_s.shape[0])
        dgates = grad.new_empty(steps, rows, 4, hid)
        da = grad.new_empty(steps - n_obs, rows, emb)
        dh, dc = grad[-1], None
        for t in range(steps - 1, -1, -1):
            dc = dh * kc[t] if dc is None else torch.addcmul(dc, dh, kc[t])
            dgate = dgates[t]
            torch.mul(coef[t, :, :3], dc[:, None], out=dgate[:, :3])
            torch.mul(coef[t, :, 3], dh, out=dgate[:, 3])
            if t == 0:
                break
            dc = dc * f[t]
            flat = dgate.view(rows, four)
            if t >= n_obs:
                d = flat @ w_cat
                k = t - n_obs
                torch.mul(d[:, :emb], mult_in[k], out=da[k])
                dh = torch.addmm(d[:, -hid:], da[k], w_fb)
            else:
                d = flat @ w_cat[:, emb:] if social else None
                dh = flat @ w_hh if d is None else d[:, -hid:]
            if social:
                torch.mul(d[:, -hid - emb : -hid], mult_s[t], out=ds[t])
                b = onehots[t].shape[0]
                torch.bmm(
                    onehots[t].transpose(1, 2), ds[t].view(b, -1, emb), out=dp[t].view(b, -1, emb)
                )
                dh = torch.addmm(dh, dp[t], w_s)
            dh = dh + grad[t - 1]
        if social:  # step 0's pooled input is 0 (h = 0), but its bias and weight still count
            torch.mul(dgates[0].view(rows, four) @ w_sin, mult_s[0], out=ds[0])
            dp[0] = 0
        dgates = dgates.view(steps, rows, four)
        dy = da @ w_e  # [T_d, R, 2]
        h_prev = hs[:-1].flatten(0, 1)
        dz = torch.cat((dgates, torch.cat((dy.new_zeros(n_obs, rows, 2), dy))), 2).flatten(0, 1)
        fed = dgates[n_obs:].flatten(0, 1)
        grads = [
            dgates[:n_obs],
            dz.t() @ h_prev,
            dz.sum(0),
            da.flatten(0, 1).t() @ torch.addmm(b_h[four:], hs[n_obs:-1].flatten(0, 1), w_h[four:].t()),
            da.sum((0, 1)),
            fed.t() @ es.flatten(0, 1),
        ]
        if social:
            grads += [
                dp.flatten(0, 1).t() @ h_prev,
                ds.sum((0, 1)),
                dgates.flatten(0, 1).t() @ ss.flatten(0, 1),
            ]
        else:
            grads += [None] * 3
        return (*grads, None, None, None, None)


def recur(*inputs) -> Tensor:
    """:class:`Recurrence` when a gradient is wanted, else the same steps unrecorded."""
    if torch.is_grad_enabled() and any(isinstance(x, Tensor) and x.requires_grad for x in inputs):
        return Recurrence.apply(*inputs)
    return _run(None, *inputs)
