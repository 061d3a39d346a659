"""torchmetrics for calibration (ΔESV) and displacement (ADE / FDE, best-of-N)."""

from calibration.metrics.displacement import ADE, FDE, BestOfN, ade, best_of_n, fde
from calibration.metrics.esv import DeltaESV, delta_esv

__all__ = ["ADE", "FDE", "BestOfN", "DeltaESV", "ade", "best_of_n", "delta_esv", "fde"]
