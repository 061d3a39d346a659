"""Social-LSTM (SLSTM), after Golchoubian et al.'s PolarCollisionGrid code (built on
quancore/social-lstm): the VLSTM of :mod:`calibration.models.vanilla_lstm` plus social pooling.

Per step and pedestrian: the one-step displacement → Linear 2→64 → ReLU → Dropout 0.5; the
social tensor (a 4×4 grid over an 8 m square centred on the pedestrian, each cell summing the
hidden states of the other pedestrians inside it: 4·4·128 = 2048 values) → Linear 2048→64 →
ReLU → Dropout 0.5; both concatenated → LSTMCell(128, 128) → Linear 128→5. The grid is rebuilt
every step from the current positions (over the horizon, last observed position + the
predicted mean displacements, which are also fed back as inputs: no teacher forcing).
"""

from __future__ import annotations

from functools import partial

import torch
from torch import Tensor, nn

from calibration import PRED_LEN
from calibration.models.recurrent import Social, dropout_mask, recur
from calibration.models.scenes import check_scenes


def neighbours(mask: Tensor) -> Tensor:
    """Which slot pairs ``[..., i, j]`` may pool: both real, i ≠ j (``mask [..., N]``)."""
    n = mask.shape[-1]
    others = ~torch.eye(n, dtype=torch.bool, device=mask.device)
    return others & mask[..., :, None] & mask[..., None, :]


def occupancy(pos: Tensor, pairs: Tensor, grid_size: int = 4, neighborhood: float = 8.0) -> Tensor:
    """Social grids ``[..., N, N · grid_size²]``: 1 where pedestrian j lies in cell c of
    pedestrian i's grid (row i, column j · grid_size² + c), else 0.

    ``pos [..., N, 2]`` current positions, ``pairs [..., N, N]`` from :func:`neighbours`.
    Neighbour j falls in cell (cx, cy) = ⌊(pos_j − pos_i + L/2) / L · grid_size⌋ of pedestrian
    i's square of side L when pos_j − pos_i ∈ [−L/2, L/2) in both axes (exactly when
    0 ≤ cx, cy < grid_size); cell index cx + cy · grid_size. The original's social tensor of
    hidden states ``h [..., N, H]`` is ``einsum("ijc,jh->ich", onehot.unflatten(-1, (N, G²)), h)``.
    """
    rel = pos[..., None, :, :] - pos[..., :, None, :] + neighborhood / 2  # [..., i, j, 2]
    cell = torch.floor(rel / neighborhood * grid_size)
    inside = ((cell >= 0) & (cell < grid_size)).all(-1) & pairs
    index = torch.where(inside, cell[..., 0] + cell[..., 1] * grid_size, -1.0)
    cells = torch.arange(grid_size * grid_size, device=pos.device, dtype=pos.dtype)
    return (index[..., None] == cells).flatten(-2).to(pos.dtype)


class SocialLSTM(nn.Module):
    """SLSTM: ``obs [B, N, T_obs, 2]``, ``mask [B, N]`` → raw ``[B, N, pred_len, 5]``.

    Permutation equivariant: pooling sums over neighbours by grid cell, the rest is per
    pedestrian, so permuting a scene's pedestrians permutes their outputs. Padding-invariant:
    padded slots (zeroed, whatever they hold) never enter a real pedestrian's grid.
    """

    def __init__(
        self,
        embedding_size: int = 64,
        hidden_size: int = 128,
        grid_size: int = 4,
        neighborhood_size: float = 8.0,
        dropout: float = 0.5,
        pred_len: int = PRED_LEN,
        score_observed: bool = False,
    ) -> None:
        super().__init__()
        self.pred_len = pred_len
        self.score_observed = score_observed
        self.hidden_size = hidden_size
        self.grid_size = grid_size
        self.neighborhood_size = neighborhood_size
        self.input_embedding = nn.Sequential(
            nn.Linear(2, embedding_size), nn.ReLU(), nn.Dropout(dropout)
        )
        self.tensor_embedding = nn.Sequential(
            nn.Linear(grid_size * grid_size * hidden_size, embedding_size),
            nn.ReLU(),
            nn.Dropout(dropout),
        )
        self.cell = nn.LSTMCell(2 * embedding_size, hidden_size)
        self.output = nn.Linear(hidden_size, 5)

    def forward(self, obs: Tensor, mask: Tensor) -> Tensor:
        """``obs [B, N, T_obs, 2]`` positions, ``mask [B, N]`` → raw ``[B, N, pred_len, 5]``;
        with ``score_observed`` the one-step predictions of the observed transitions come first
        (``[B, N, T_obs - 2 + pred_len, 5]``), as for :class:`VanillaLSTM`."""
        check_scenes(obs, mask)
        mask = mask.bool()
        b, n = mask.shape
        obs = torch.where(mask[:, :, None, None], obs, 0.0)
        disp = obs.diff(dim=2).permute(2, 0, 1, 3).flatten(1, 2)  # [T_e, B · N, 2]
        cell, out = self.cell, self.output
        linear, social = self.input_embedding[0], self.tensor_embedding[0]
        n_obs, rows, emb, fed = disp.shape[0], b * n, linear.out_features, self.pred_len - 1
        shape = (n_obs + fed, rows, emb)
        drop_in, drop_s = self.input_embedding[2], self.tensor_embedding[2]  # their own modes
        m_in = dropout_mask(drop_in.p, drop_in.training, *shape, like=disp)
        m_s = dropout_mask(drop_s.p, drop_s.training, *shape, like=disp)
        e = torch.relu(linear(disp))
        gx = (e if m_in is None else e * m_in[:n_obs]) @ cell.weight_ih[:, :emb].t()
        cells = self.grid_size**2
        pairs = neighbours(mask)
        grid = partial(
            occupancy, pairs=pairs, grid_size=self.grid_size, neighborhood=self.neighborhood_size
        )
        with torch.no_grad():
            observed = grid(obs[:, :, 1:].transpose(1, 2), pairs=pairs[:, None]).transpose(0, 1)
        states = recur(
            gx,
            torch.cat((cell.weight_hh, out.weight[:2])),
            torch.cat((cell.bias_ih + cell.bias_hh, out.bias[:2])),
            linear.weight,
            linear.bias,
            cell.weight_ih[:, :emb],
            social.weight.view(emb, cells, -1).transpose(0, 1).reshape(cells * emb, -1),
            social.bias,
            cell.weight_ih[:, emb:],
            None if m_in is None else m_in[n_obs:],
            m_s,
            fed,
            Social(grid, observed, obs[:, :, -1]),
        )  # [T_e + pred_len - 1, B · N, H]
        if not self.score_observed:
            states = states[n_obs - 1 :]
        return out(states).view(-1, b, n, 5).permute(1, 2, 0, 3)
