"""VLSTM / SLSTM: the one-node recurrence with its hand-written backward against the
original step-by-step ``LSTMCell`` loops (kept here as the slow reference), outputs and
gradients (inputs and every parameter), dropout included; and the social grid against a
per-pair loop."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from calibration.models import build_model, social_lstm, vanilla_lstm
from calibration.models.recurrent import dropout_mask
from calibration.models.social_lstm import neighbours, occupancy

TOL = {"rtol": 1e-5, "atol": 1e-5}


def scenes(sizes: list[int], slots: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Pedestrians walking within a few metres of each other (so the grid has neighbours)
    at random slots, NaN in the padding: ``obs [B, slots, 8, 2]``, ``mask [B, slots]``."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.full((len(sizes), slots, 8, 2), math.nan)
    mask = torch.zeros(len(sizes), slots, dtype=torch.bool)
    for b, n in enumerate(sizes):
        start = torch.rand(n, 1, 2, generator=g) * 6 - 3
        steps = torch.randn(n, 1, 2, generator=g) * 0.4 + 0.05 * torch.randn(n, 8, 2, generator=g)
        idx = torch.randperm(slots, generator=g)[:n]
        obs[b, idx], mask[b, idx] = start + steps.cumsum(1), True
    return obs, mask


def social_tensor_loop(pos, hidden, mask, grid_size=4, neighborhood=8.0):
    """The original's social tensor ``[B, N, G² · H]``, one (i, j) pair at a time."""
    b_, n, h = hidden.shape
    out = torch.zeros(b_, n, grid_size**2, h, dtype=hidden.dtype)
    for b in range(b_):
        for i in range(n):
            for j in range(n):
                if i == j or not (mask[b, i] and mask[b, j]):
                    continue
                rel = pos[b, j] - pos[b, i] + neighborhood / 2
                cell = torch.floor(rel / neighborhood * grid_size)
                if ((rel >= 0) & (rel < neighborhood) & (cell >= 0) & (cell < grid_size)).all():
                    out[b, i, int(cell[0] + cell[1] * grid_size)] += hidden[b, j]
    return out.flatten(2)


def social_tensor(pos, hidden, mask, grid_size=4, neighborhood=8.0):
    """The original's social tensor, vectorised as the model computed it before."""
    n = pos.shape[1]
    rel = pos[:, None, :, :] - pos[:, :, None, :] + neighborhood / 2
    cell = torch.floor(rel / neighborhood * grid_size)
    inside = ((rel >= 0) & (rel < neighborhood) & (cell >= 0) & (cell < grid_size)).all(-1)
    inside = inside & ~torch.eye(n, dtype=torch.bool) & mask[:, :, None] & mask[:, None, :]
    index = (cell[..., 0] + cell[..., 1] * grid_size).long()
    onehot = ((index[..., None] == torch.arange(grid_size**2)) & inside[..., None]).float()
    return torch.einsum("bijc,bjh->bich", onehot, hidden).flatten(2)


def embed(layers: nn.Sequential, x: torch.Tensor, drop: torch.Tensor | None) -> torch.Tensor:
    """Linear → ReLU → dropout with the given multipliers (None: dropout off)."""
    e = torch.relu(layers[0](x))
    return e if drop is None else e * drop


def reference_vlstm(model, obs, mask, drops):
    """The original VLSTM loop; ``drops [T_e + T_d, P, E]`` or None, one row per step."""
    mask = mask.bool()
    disp = obs[mask].diff(dim=1)
    h = disp.new_zeros(len(disp), model.hidden_size)
    c = torch.zeros_like(h)
    outputs = []
    n_obs = disp.shape[1]
    for t in range(n_obs):
        x = embed(model.input_embedding, disp[:, t], None if drops is None else drops[t])
        h, c = model.cell(x, (h, c))
        if model.score_observed and t + 1 < n_obs:
            outputs.append(model.output(h))
    outputs.append(model.output(h))
    for k in range(model.pred_len - 1):
        drop = None if drops is None else drops[n_obs + k]
        h, c = model.cell(embed(model.input_embedding, outputs[-1][:, :2], drop), (h, c))
        outputs.append(model.output(h))
    raw = obs.new_zeros(*mask.shape, len(outputs), 5)
    raw[mask] = torch.stack(outputs, 1)
    return raw


def reference_slstm(model, obs, mask, drops):
    """The original SLSTM loop; ``drops`` = (input, pooled) multipliers ``[T, B · N, E]``."""
    mask = mask.bool()
    b, n = mask.shape
    obs = torch.where(mask[:, :, None, None], obs, 0.0)
    disp = obs.diff(dim=2)
    h = obs.new_zeros(b, n, model.hidden_size)
    c = torch.zeros_like(h)

    def step(t, d, pos, h, c):
        pooled = social_tensor(pos, h, mask, model.grid_size, model.neighborhood_size)
        d_in, d_s = (None, None) if drops is None else (x[t].view(b, n, -1) for x in drops)
        x = torch.cat(
            (embed(model.input_embedding, d, d_in), embed(model.tensor_embedding, pooled, d_s)),
            -1,
        )
        h, c = model.cell(x.flatten(0, 1), (h.flatten(0, 1), c.flatten(0, 1)))
        return h.view(b, n, -1), c.view(b, n, -1)

    outputs = []
    n_obs = disp.shape[2]
    for t in range(n_obs):
        h, c = step(t, disp[:, :, t], obs[:, :, t + 1], h, c)
        if model.score_observed and t + 1 < n_obs:
            outputs.append(model.output(h))
    pos = obs[:, :, -1]
    for k in range(model.pred_len):
        raw = model.output(h)
        outputs.append(raw)
        if k + 1 < model.pred_len:
            pos = pos + raw[..., :2]
            h, c = step(n_obs + k, raw[..., :2], pos, h, c)
    return torch.stack(outputs, 2)


REFERENCES = {"vlstm": (vanilla_lstm, reference_vlstm), "slstm": (social_lstm, reference_slstm)}


@pytest.mark.parametrize("name", ["vlstm", "slstm"])
@pytest.mark.parametrize("score_observed", [False, True])
@pytest.mark.parametrize("mode", ["train_dropout", "train", "eval"])
def test_recurrence_matches_reference_loop(name, score_observed, mode, monkeypatch):
    """Outputs and the gradients of a random projection of them, w.r.t. the observed
    positions and every parameter, equal the original loop's (dropout: the same multipliers
    for both, drawn by the model and handed to the reference)."""
    module, reference = REFERENCES[name]
    dropout = 0.5 if mode == "train_dropout" else 0.0
    model = build_model(name, dropout=dropout, score_observed=score_observed).train(mode != "eval")
    drawn = []

    def recording_mask(*args, **kwargs):
        drawn.append(dropout_mask(*args, **kwargs))
        return drawn[-1]

    monkeypatch.setattr(module, "dropout_mask", recording_mask)
    obs, mask = scenes([4, 1, 6, 3], 7, seed=1)
    obs_fast = obs.clone().requires_grad_(True)
    fast = model(obs_fast, mask)
    drops = drawn[0] if name == "vlstm" else tuple(drawn) if drawn[0] is not None else None
    if mode == "train_dropout":
        assert drops is not None
    obs_ref = obs.clone().requires_grad_(True)
    ref = reference(model, obs_ref, mask, drops)
    assert fast.shape == ref.shape == (4, 7, 18 if score_observed else 12, 5)
    torch.testing.assert_close(fast[mask], ref[mask], **TOL)
    weight = torch.randn(ref.shape, generator=torch.Generator().manual_seed(2))
    params = list(model.parameters())
    g_fast = torch.autograd.grad((fast * weight)[mask].sum(), [obs_fast, *params])
    g_ref = torch.autograd.grad((ref * weight)[mask].sum(), [obs_ref, *params])
    names = ["obs"] + [n for n, _ in model.named_parameters()]
    for pname, a, b in zip(names, g_fast, g_ref, strict=True):
        a, b = torch.nan_to_num(a), torch.nan_to_num(b)  # NaN padding: no gradient either way
        torch.testing.assert_close(a, b, **TOL, msg=lambda m, p=pname: f"{p}: {m}")
        assert b.abs().max() > 0 or pname.startswith("obs"), pname
    with torch.no_grad():  # the unrecorded path (evaluation) gives the same outputs
        drawn.clear()
        model.eval()
        torch.testing.assert_close(model(obs, mask)[mask], reference(model, obs, mask, None)[mask])


@pytest.mark.parametrize("name", ["vlstm", "slstm"])
def test_recurrence_reads_no_uninitialised_memory(name, monkeypatch):
    """The recurrence leaves buffers that every step overwrites unfilled: with uninitialised
    memory filled with NaN, outputs and gradients are unchanged (and finite)."""
    obs, mask = scenes([4, 1, 6, 3], 7, seed=1)
    obs = torch.nan_to_num(obs)

    def run():
        torch.manual_seed(0)
        model = build_model(name).train()
        out = model(obs, mask)
        grads = torch.autograd.grad(out[mask].square().sum(), list(model.parameters()))
        return [out[mask], *grads]

    plain = run()
    monkeypatch.setattr(torch.utils.deterministic, "fill_uninitialized_memory", True)
    torch.use_deterministic_algorithms(True)
    try:
        poisoned = run()
    finally:
        torch.use_deterministic_algorithms(False)
    for a, b in zip(plain, poisoned, strict=True):
        assert torch.isfinite(b).all()
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_occupancy_matches_pair_loop():
    """The one-hot grid reproduces the original's social tensor, pair by pair, including
    neighbours on the square's edges (−L/2 inside, +L/2 outside) and padded slots."""
    obs, mask = scenes([5, 3, 6], 6, seed=3)
    pos = torch.nan_to_num(obs[:, :, -1])
    pos[0, mask[0].nonzero()[:2, 0]] = torch.tensor([[0.0, 0.0], [-4.0, 3.0]])  # on the edges
    pos[1, mask[1].nonzero()[:2, 0]] = torch.tensor([[0.0, 0.0], [4.0, 0.0]])
    hidden = torch.randn(3, 6, 5, dtype=torch.float64)
    onehot = occupancy(pos.double(), neighbours(mask)).view(3, 6, 6, 16)
    pooled = torch.einsum("bijc,bjh->bich", onehot, hidden).flatten(2)
    torch.testing.assert_close(pooled, social_tensor_loop(pos.double(), hidden, mask))
    assert onehot.sum() > 5  # the scenes have neighbours


def test_dropout_mask_is_inverted_dropout():
    like = torch.zeros(())
    assert dropout_mask(0.5, False, 3, like=like) is None
    assert dropout_mask(0.0, True, 3, like=like) is None
    torch.manual_seed(0)
    m = dropout_mask(0.25, True, 400, 500, like=like)
    assert m.unique().tolist() == [0.0, torch.tensor(1 / 0.75).item()]
    assert abs((m == 0).float().mean().item() - 0.25) < 0.005
