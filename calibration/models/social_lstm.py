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

import torch
from torch import Tensor, nn

from calibration import PRED_LEN
from calibration.models.scenes import check_scenes


def social_tensor(
    pos: Tensor, hidden: Tensor, mask: Tensor, grid_size: int = 4, neighborhood: float = 8.0
) -> Tensor:
    """Grid-pooled hidden states ``[B, N, grid_size² · H]`` (cell-major).

    ``pos [B, N, 2]`` current positions, ``hidden [B, N, H]``, ``mask [B, N]``. Neighbour j
    falls in cell (cx, cy) = ⌊(pos_j − pos_i + L/2) / L · grid_size⌋ of pedestrian i's square
    of side L when pos_j − pos_i ∈ [−L/2, L/2) in both axes; cell index cx + cy · grid_size.
    A pedestrian is not its own neighbour; padded slots are nobody's neighbour.
    """
    n = pos.shape[1]
    rel = pos[:, None, :, :] - pos[:, :, None, :] + neighborhood / 2  # [B, i, j, 2]
    cell = torch.floor(rel / neighborhood * grid_size)
    inside = ((rel >= 0) & (rel < neighborhood) & (cell >= 0) & (cell < grid_size)).all(-1)
    others = ~torch.eye(n, dtype=torch.bool, device=pos.device)
    inside = inside & others & mask[:, :, None] & mask[:, None, :]
    index = (cell[..., 0] + cell[..., 1] * grid_size).long()  # [B, i, j]
    cells = torch.arange(grid_size * grid_size, device=pos.device)
    onehot = ((index[..., None] == cells) & inside[..., None]).to(hidden.dtype)  # [B, i, j, G²]
    return torch.einsum("bijc,bjh->bich", onehot, hidden).flatten(2)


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

    def _step(
        self, disp: Tensor, pos: Tensor, state: tuple[Tensor, Tensor], mask: Tensor
    ) -> tuple[Tensor, Tensor]:
        """One LSTM step on ``disp, pos [B, N, 2]``; ``state`` = (h, c) ``[B, N, H]`` each."""
        h, c = state
        b, n, _ = h.shape
        pooled = social_tensor(pos, h, mask, self.grid_size, self.neighborhood_size)
        x = torch.cat((self.input_embedding(disp), self.tensor_embedding(pooled)), -1)
        h, c = self.cell(x.flatten(0, 1), (h.flatten(0, 1), c.flatten(0, 1)))
        return h.view(b, n, -1), c.view(b, n, -1)

    def forward(self, obs: Tensor, mask: Tensor) -> Tensor:
        """``obs [B, N, T_obs, 2]`` positions, ``mask [B, N]`` → raw ``[B, N, pred_len, 5]``;
        with ``score_observed`` the one-step predictions of the observed transitions come first
        (``[B, N, T_obs - 2 + pred_len, 5]``), as for :class:`VanillaLSTM`."""
        check_scenes(obs, mask)
        mask = mask.bool()
        obs = torch.where(mask[:, :, None, None], obs, 0.0)
        disp = obs.diff(dim=2)
        h = obs.new_zeros(*obs.shape[:2], self.hidden_size)
        state = (h, torch.zeros_like(h))
        outputs = []
        for t in range(disp.shape[2]):
            state = self._step(disp[:, :, t], obs[:, :, t + 1], state, mask)
            if self.score_observed and t + 1 < disp.shape[2]:
                outputs.append(self.output(state[0]))  # predicts observed displacement t + 2
        pos = obs[:, :, -1]
        for k in range(self.pred_len):
            raw = self.output(state[0])
            outputs.append(raw)
            if k + 1 < self.pred_len:
                pos = pos + raw[..., :2]
                state = self._step(raw[..., :2], pos, state, mask)
        return torch.stack(outputs, 2)
