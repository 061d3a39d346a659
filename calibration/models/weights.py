"""Load published weights (plain state_dicts) into our architectures, strictly."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from torch import Tensor, nn


class WeightsError(ValueError):
    """Weights that cannot be loaded; the message names the file and what does not fit."""


def _listing(items: list[str], limit: int = 6) -> str:
    shown = ", ".join(items[:limit])
    return shown + (f" and {len(items) - limit} more" if len(items) > limit else "")


def load_published_weights(model: nn.Module, path: str | Path) -> nn.Module:
    """Load the state_dict at ``path`` into ``model`` with ``strict=True`` and return the model.

    The file is read with ``torch.load(weights_only=True, map_location="cpu")``. A missing or
    unreadable file, a file that is not a plain ``{name: tensor}`` mapping, and weights whose
    keys or shapes do not fit the model each raise one :class:`WeightsError` naming the file
    and every missing / unexpected key and mismatched shape.
    """
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"{path}: no such weights file; check the path.")
    try:
        state = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:  # noqa: BLE001 - any unpickling failure is reported the same way
        raise WeightsError(
            f"{path}: cannot be read as PyTorch weights ({type(err).__name__}: {err})."
        ) from None
    if not isinstance(state, Mapping) or not all(
        isinstance(k, str) and isinstance(v, Tensor) for k, v in state.items()
    ):
        raise WeightsError(
            f"{path}: expected a plain state_dict (parameter names → tensors), found a "
            f"{type(state).__name__} that is not one."
        )
    expected = model.state_dict()
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    mismatched = [
        f"{k} (file {tuple(state[k].shape)}, model {tuple(v.shape)})"
        for k, v in expected.items()
        if k in state and state[k].shape != v.shape
    ]
    problems = [
        f"{label} {_listing(keys)}"
        for label, keys in (
            ("missing keys", missing),
            ("unexpected keys", unexpected),
            ("mismatched shapes", mismatched),
        )
        if keys
    ]
    if problems:
        raise WeightsError(
            f"{path}: these weights do not fit {type(model).__name__}: {'; '.join(problems)}."
        )
    model.load_state_dict(state, strict=True)
    return model
