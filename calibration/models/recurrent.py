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
    # Buffers every step overwrites are left unfilled; only the initial states are zeroed.
    hs, cs = gx.new_empty(steps + 1, rows, hid), gx.new_empty(steps + 1, rows, hid)
    hs[0], cs[0] = 0, 0
    act, tcs = gx.new_empty(steps, rows, four), gx.new_empty(steps, rows, hid)
    pre_in, es = gx.new_empty(n_fed, rows, emb), gx.new_empty(n_fed, rows, emb)
    pre_s, ss = gx.new_empty(steps, rows, emb), gx.new_empty(steps, rows, emb)  # SLSTM only
    # Per-step views, taken once (indexing a tensor every step costs as much as an op).
    h_t, c_t, act_t, tc_t = hs.unbind(), cs.unbind(), act.unbind(), tcs.unbind()
    gx_t, pre_t, e_t, pre_st, s_t = (
        gx.unbind(),
        pre_in.unbind(),
        es.unbind(),
        pre_s.unbind(),
        ss.unbind(),
    )
    m_t = (None,) * n_fed if m_in is None else m_in.unbind()
    ms_t = (None,) * steps if m_s is None else m_s.unbind()
    observed = () if social is None else social.observed.unbind()
    onehots = []  # the grids of every step, kept for backward
    pos = None if social is None else social.pos
    w_ht, w_et, w_int = w_h.t(), w_e.t(), w_in.t()
    w_st = None if w_s is None else w_s.t()
    w_sint = None if w_sin is None else w_sin.t()
    for t in range(steps):
        h = h_t[t]
        z = torch.addmm(b_h, h, w_ht) if t else b_h.expand(rows, -1)
        if t < n_obs:
            gates = z[:, :four] + gx_t[t]
        else:
            k = t - n_obs
            y = z[:, four:]
            e = torch.clamp_min(torch.addmm(b_e, y, w_et, out=pre_t[k]), 0, out=e_t[k])
            if m_t[k] is not None:
                e.mul_(m_t[k])
            gates = torch.addmm(z[:, :four], e, w_int)
            if social is not None:
                pos = pos + y.view_as(pos)
        if social is not None:
            onehot = observed[t] if t < n_obs else social.grid(pos)
            if ctx is not None:
                onehots.append(onehot)
            if t:
                b = onehot.shape[0]
                pooled = (h @ w_st).view(b, -1, emb)  # [B, N · G², E]
                torch.baddbmm(b_s, onehot, pooled, out=pre_st[t].view(b, -1, emb))
            else:  # h = 0: nothing to pool
                pre_st[t].copy_(b_s.expand(rows, -1))
            s = torch.clamp_min(pre_st[t], 0, out=s_t[t])
            if ms_t[t] is not None:
                s.mul_(ms_t[t])
            gates = torch.addmm(gates, s, w_sint)
        a = act_t[t]
        torch.sigmoid(gates, out=a)
        i, f, g, o = a.chunk(4, 1)
        torch.tanh(gates[:, 2 * hid : 3 * hid], out=g)
        c = torch.addcmul(f * c_t[t], i, g, out=c_t[t + 1])
        torch.mul(o, torch.tanh(c, out=tc_t[t]), out=h_t[t + 1])
    if ctx is not None:
        ctx.save_for_backward(w_h, b_h, w_e, w_in, w_s, w_sin, m_in, m_s)
        ctx.keep = (hs, cs, act, tcs, pre_in, es, pre_s, ss, onehots)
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
        hs, cs, act, tcs, pre_in, es, pre_s, ss, onehots = ctx.keep
        n_obs, social = ctx.n_obs, ctx.social
        steps, rows, hid = grad.shape
        four, emb = 4 * hid, w_in.shape[1]
        act_t, tc_t, c_t = act.unbind(), tcs.unbind(), cs.unbind()
        mult_in = _relu_mult(pre_in, m_in).unbind()
        w_hh = w_h[:four]
        w_fb = w_e @ w_h[four:]  # da ↦ its share of dh, through the fed-back displacement
        # One product per step for the gates' input-side gradients: [e | s | h].
        w_cat = torch.cat((w_in, w_sin, w_hh), 1) if social else torch.cat((w_in, w_hh), 1)
        w_obs = w_cat[:, emb:] if social else w_hh  # observed steps: no fed-back input
        dz = grad.new_empty(steps, rows, w_h.shape[0])  # ∂/∂ (gates, fed-back displacement)
        dz[:n_obs, :, four:] = 0  # observed steps feed nothing back; the rest is written below
        da = grad.new_empty(steps - n_obs, rows, emb)
        dz_t, da_t, grad_t = dz.unbind(), da.unbind(), grad.unbind()
        if social:
            mult_s = _relu_mult(pre_s, m_s).unbind()
            ds, dp = grad.new_empty(steps, rows, emb), grad.new_empty(steps, rows, w_s.shape[0])
            dp[0] = 0  # step 0 pools nothing (h = 0); the others are written below
            ds_t, dp_t = ds.unbind(), dp.unbind()
        dh, dc = grad_t[-1], None
        for t in range(steps - 1, -1, -1):  # step by step: the small tensors stay in cache
            i, f, g, o = act_t[t].chunk(4, 1)
            flat = dz_t[t][:, :four]
            dgi, dgf, dgg, dgo = flat.chunk(4, 1)
            dho = dh * o
            q = dho * tc_t[t]
            torch.addcmul(q, q, o, value=-1, out=dgo)  # dh · tanh c · o (1 − o)
            dc = dho if dc is None else dc + dho
            dc = torch.addcmul(dc, q, tc_t[t], value=-1)  # + dh · o (1 − tanh² c)
            u = dc * i
            v = u * g
            torch.addcmul(u, v, g, value=-1, out=dgg)  # dc · i (1 − g²)
            torch.addcmul(v, v, i, value=-1, out=dgi)  # dc · g · i (1 − i)
            w = dc * c_t[t] * f
            torch.addcmul(w, w, f, value=-1, out=dgf)  # dc · c_prev · f (1 − f)
            if t >= n_obs:
                d = flat @ w_cat
                k = t - n_obs
                torch.mul(d[:, :emb], mult_in[k], out=da_t[k])
                dh = torch.addmm(d[:, -hid:], da_t[k], w_fb)
            elif t or social:
                d = flat @ w_obs
                dh = d[:, -hid:]
            if social:
                torch.mul(d[:, -hid - emb : -hid], mult_s[t], out=ds_t[t])
                if t:
                    b = onehots[t].shape[0]
                    out = dp_t[t].view(b, -1, emb)
                    torch.bmm(onehots[t].transpose(1, 2), ds_t[t].view(b, -1, emb), out=out)
                    dh = torch.addmm(dh, dp_t[t], w_s)
            if t == 0:
                break
            dc = dc * f
            dh = dh + grad_t[t - 1]
        y = torch.addmm(b_h[four:], hs[n_obs:-1].flatten(0, 1), w_h[four:].t())
        dz[n_obs:, :, four:] = da @ w_e
        flat, h_prev = dz.flatten(0, 1), hs[:-1].flatten(0, 1)
        fed = dz[n_obs:, :, :four].flatten(0, 1)
        grads = [
            dz[:n_obs, :, :four],
            flat.t() @ h_prev,
            flat.sum(0),
            da.flatten(0, 1).t() @ y,
            da.sum((0, 1)),
            fed.t() @ es.flatten(0, 1),
        ]
        if social:
            grads += [
                dp.flatten(0, 1).t() @ h_prev,
                ds.sum((0, 1)),
                dz[:, :, :four].flatten(0, 1).t() @ ss.flatten(0, 1),
            ]
        else:
            grads += [None] * 3
        return (*grads, None, None, None, None)


def recur(*inputs) -> Tensor:
    """:class:`Recurrence` when a gradient is wanted, else the same steps unrecorded."""
    if torch.is_grad_enabled() and any(isinstance(x, Tensor) and x.requires_grad for x in inputs):
        return Recurrence.apply(*inputs)
    return _run(None, *inputs)
