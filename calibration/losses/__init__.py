"""Training losses, one signature for all: ``loss(mean, cov, target, mask) -> scalar``.

Shapes: ``mean [B, N, T, 2]``, ``cov [B, N, T, 2, 2]``, ``target [B, N, T, 2]``,
``mask [B, N, T]`` (bool, False for padded slots, which never influence the value).
"""

from __future__ import annotations

import inspect

from torch import nn

from calibration.losses.cdf import CDFLoss, estimated_cdf
from calibration.losses.mhd import MHDLoss
from calibration.losses.nll import NLLLoss

#: ``cdf_level`` is the CDF loss under its own name (its config sets ``grid: level``), so that
#: its runs are tagged apart from the paper's grid.
LOSSES: dict[str, type[nn.Module]] = {
    "nll": NLLLoss,
    "mhd": MHDLoss,
    "cdf": CDFLoss,
    "cdf_level": CDFLoss,
}

__all__ = ["LOSSES", "CDFLoss", "MHDLoss", "NLLLoss", "build_loss", "estimated_cdf"]


def build_loss(name: str, **kwargs) -> nn.Module:
    """Instantiate the loss registered as ``name`` (``nll | mhd | cdf | cdf_level``)."""
    if name not in LOSSES:
        raise ValueError(f"unknown loss {name!r}; choose one of {list(LOSSES)} (loss=<name>).")
    cls = LOSSES[name]
    params = {
        p.name: p
        for p in inspect.signature(cls).parameters.values()
        if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    }
    required = [n for n, p in params.items() if p.default is p.empty]
    unknown = sorted(set(kwargs) - set(params))
    missing = [n for n in required if n not in kwargs]
    if unknown or missing:
        problems = [f"unknown option(s) {unknown}"] * bool(unknown)
        problems += [f"missing required option(s) {missing}"] * bool(missing)
        raise ValueError(
            f"loss {name!r}: {' and '.join(problems)}; it accepts {list(params)}"
            f" (required: {required})."
        )
    return cls(**kwargs)
