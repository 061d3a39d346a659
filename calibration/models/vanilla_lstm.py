"""Vanilla LSTM (VLSTM), after Golchoubian et al.'s PolarCollisionGrid code (built on
quancore/social-lstm): per-step displacement → Linear 2→64 → ReLU → Dropout 0.5 →
LSTMCell(64, 128) → Linear 128→5. Observed displacements are fed during the observation;
over the horizon the predicted mean displacements are fed back (no teacher forcing).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from calibration import PRED_LEN


class VanillaLSTM(nn.Module):
    """Per-pedestrian LSTM; pedestrians are independent (permutation equivariant)."""

    def __init__(
        self,
        embedding_size: int = 64,
        hidden_size: int = 128,
        dropout: float = 0.5,
        pred_len: int = PRED_LEN,
    ) -> None:
        super().__init__()
        self.pred_len = pred_len
        self.hidden_size = hidden_size
        self.input_embedding = nn.Sequential(
            nn.Linear(2, embedding_size), nn.ReLU(), nn.Dropout(dropout)
        )
        self.cell = nn.LSTMCell(embedding_size, hidden_size)
        self.output = nn.Linear(hidden_size, 5)

    def forward(self, obs: Tensor, mask: Tensor) -> Tensor:
        """``obs [B, N, T_obs, 2]``, ``mask [B, N]`` → raw ``[B, N, pred_len, 5]``."""
        B, N, T_obs, _ = obs.shape
        disp = (obs[:, :, 1:] - obs[:, :, :-1]).reshape(B * N, T_obs - 1, 2)
        h = obs.new_zeros(B * N, self.hidden_size)
        c = torch.zeros_like(h)
        for t in range(T_obs - 1):
            h, c = self.cell(self.input_embedding(disp[:, t]), (h, c))
        outputs = []
        for _ in range(self.pred_len):
            raw = self.output(h)
            outputs.append(raw)
            h, c = self.cell(self.input_embedding(raw[:, :2]), (h, c))
        return torch.stack(outputs, 1).reshape(B, N, self.pred_len, 5)
