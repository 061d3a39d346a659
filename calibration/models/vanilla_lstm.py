"""Vanilla LSTM (VLSTM), after Golchoubian et al.'s PolarCollisionGrid code (built on
quancore/social-lstm): per-step displacement → Linear 2→64 → ReLU → Dropout 0.5 →
LSTMCell(64, 128) → Linear 128→5. Observed displacements are fed during the observation;
over the horizon the predicted mean displacements are fed back (no teacher forcing).
``score_observed=True`` also returns the one-step predictions of the observed transitions
(as the original scores them too): raw ``[B, N, T_obs - 2 + pred_len, 5]``, horizon last.
The recurrence runs as one node with a hand-written backward (:mod:`.recurrent`).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from calibration import PRED_LEN
from calibration.models.recurrent import dropout_mask, recur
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
        disp = obs[mask].diff(dim=1).transpose(0, 1)  # [T_e, P, 2], real pedestrians only
        cell, linear, out = self.cell, self.input_embedding[0], self.output
        n_obs, rows = disp.shape[:2]
        drop = self.input_embedding[2]  # its own mode: dropout at scoring turns only it on
        m_in = dropout_mask(
            drop.p,
            drop.training,
            n_obs + self.pred_len - 1,
            rows,
            linear.out_features,
            like=disp,
        )
        emb = torch.relu(linear(disp))
        gx = (emb if m_in is None else emb * m_in[:n_obs]) @ cell.weight_ih.t()
        states = recur(
            gx,
            torch.cat((cell.weight_hh, out.weight[:2])),
            torch.cat((cell.bias_ih + cell.bias_hh, out.bias[:2])),
            linear.weight,
            linear.bias,
            cell.weight_ih,
            None,
            None,
            None,
            None if m_in is None else m_in[n_obs:],
            None,
            self.pred_len - 1,
            None,
        )  # [T_e + pred_len - 1, P, H]
        if not self.score_observed:
            states = states[n_obs - 1 :]
        raw = obs.new_zeros(*mask.shape, len(states), 5)
        raw[mask] = out(states.transpose(0, 1))
        return raw
