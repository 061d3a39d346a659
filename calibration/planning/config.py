"""Plain-dict round trip for the planning config dataclasses (Hydra / MLflow friendly)."""

from __future__ import annotations

import dataclasses
from typing import Any, Self


class DictConfig:
    """Mixin for flat dataclasses of primitives: ``to_dict()`` and a validating ``from_dict``."""

    def to_dict(self) -> dict[str, Any]:
        """The fields as a plain dict (tuples become lists, as in a YAML file)."""
        return {
            k: list(v) if isinstance(v, tuple) else v
            for k, v in dataclasses.asdict(self).items()  # type: ignore[call-overload]
        }

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None = None) -> Self:
        """Build from a plain dict; unknown keys raise one clear ``ValueError``."""
        values = dict(values or {})
        fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(values) - set(fields))
        if unknown:
            raise ValueError(
                f"unknown {cls.__name__} option(s) {unknown}; valid options are {sorted(fields)}."
            )
        for name, value in values.items():
            if isinstance(value, list):
                values[name] = tuple(value)
        return cls(**values)
