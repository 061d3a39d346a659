"""Vanilla LSTM (VLSTM), after Golchoubian et al.'s PolarCollisionGrid code (built on
quancore/social-lstm): per-step displacement → Linear 2→64 → ReLU → Dropout 0.5 →
LSTMCell(64, 128) → Linear 128→5. Observed displacements are fed during the observation;
over the horizon the predicted mean displacements are fed back (no teacher forcing).
``score_observed=True`` also returns the one-step predictions of the observed transitions
(as the original scores them too): raw ``[B, N, T_obs - 2 + pred_len, 5]``, horizon last.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from calibration import PRED_LEN
from calibration.models.scenes import check_scenes


class VanillaLSTM(nn.Module):
    """Per-pedestrian LSTM: pedestrians are independent, so the model is permutation
    equivariant, and only real pedestrians are computed (padded slots get zeros)."""

    def __init__(
        self,
        embedding_size: int = 64,
        hidden_size: int = 128,
        dropout: float = 0.5,
        pred_len: int = PRED_LEN,
        score_observed: bool = False,
    ) -> None:
        super().__init__()
        self.pred_len = pred_len
        self.score_observed = score_observed
        self.hidden_size = hidden_size
        self.input_embedding = nn.Sequential(
            nn.Linear(2, embedding_size), nn.ReLU(), nn.Dropout(dropout)
        )
        self.cell = nn.LSTMCell(embedding_size, hidden_size)
        self.output = nn.Linear(hidden_size, 5)

    def forward(self, obs: Tensor, mask: Tensor) -> Tensor:
        """``obs [B, N, T_obs, 2]``, ``mask [B, N]`` → raw ``[B, N, pred_len, 5]`` (see the
        module docstring for ``score_observed``)."""
        check_scenes(obs, mask)
        mask = mask.bool()
        disp = obs[mask].diff(dim=1)  # [P, T_obs - 1, 2], real pedestrians only
        h = disp.new_zeros(len(disp), self.hidden_size)
        c = torch.zeros_like(h)
        outputs = []
        for t in range(disp.shape[1]):
            h, c = self.cell(self.input_embedding(disp[:, t]), (h, c))
            if self.score_observed and t + 1 < disp.shape[1]:
                outputs.append(self.output(h))  # predicts observed displacement t + 2
        outputs.append(self.output(h))
        for _ in range(self.pred_len - 1):
            h, c = self.cell(self.input_embedding(outputs[-1][:, :2]), (h, c))
            outputs.append(self.output(h))
        raw = obs.new_zeros(*mask.shape, len(outputs), 5)
        raw[mask] = torch.stack(outputs, 1)
        return raw
