"""NLL plus a weighted Mahalanobis-distance term (the SLSTM+MHD baseline)."""

from __future__ import annotations

from torch import Tensor, nn

from calibration.losses.nll import valid_entries


class MHDLoss(nn.Module):
    """mean(−log N) + ``weight`` · mean Mahalanobis distance (not squared), over valid entries.

    Inputs as in :mod:`calibration.losses.nll`: ``mean [B, N, T, 2]``, ``cov [B, N, T, 2, 2]``,
    ``target [B, N, T, 2]``, ``mask [B, N, T]`` → scalar.
    """

    def __init__(self, weight: float = 10.0) -> None:
        super().__init__()
        if weight < 0:
            raise ValueError(f"MHD weight must be ≥ 0, got {weight}")
        self.weight = float(weight)

    def forward(self, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor) -> Tensor:
        g, x, _ = valid_entries(mean, cov, target, mask)
        return -g.log_prob(x).mean() + self.weight * g.mahalanobis(x).mean()

    def extra_repr(self) -> str:
        return f"weight={self.weight}"
