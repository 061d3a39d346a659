"""Trajectory architectures as plain ``nn.Module``s, built by name.

Every architecture shares one interface::

    model(obs, mask) -> raw
    obs  [B, N, 8, 2]  observed positions (metres) of the N pedestrian slots of B scenes
    mask [B, N]        True for real pedestrians, False for padded slots
    raw  [B, N, 12, 5] per predicted step (μx, μy, raw σx, raw σy, raw ρ) of the step's
                       displacement; turned into a Gaussian by ``Gaussian2D.from_raw``.

Padded slots never influence real pedestrians; their outputs are arbitrary (finite) values.
"""

from __future__ import annotations

from importlib import import_module

from torch import nn

ARCHITECTURES = {
    "vlstm": "calibration.models.vanilla_lstm:VanillaLSTM",
    "slstm": "calibration.models.social_lstm:SocialLSTM",
    "social_stgcnn": "calibration.models.social_stgcnn:SocialSTGCNN",
    "dstigcn": "calibration.models.dstigcn:DSTIGCN",
}


def build_model(name: str, **kwargs) -> nn.Module:
    """Instantiate the architecture registered as ``name`` with its keyword arguments."""
    if name not in ARCHITECTURES:
        raise ValueError(
            f"unknown model {name!r}; choose one of {sorted(ARCHITECTURES)} (model=<name>)."
        )
    module_name, cls_name = ARCHITECTURES[name].split(":")
    cls = getattr(import_module(module_name), cls_name)
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise ValueError(f"model {name!r} does not accept these options: {err}") from None


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
