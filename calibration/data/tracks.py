"""Parse and validate ETH/UCY four-column track files (``frame  pedestrian  x  y``)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


class DataFileError(ValueError):
    """A track file that cannot be used; the message names the file, the line and the fix."""


def read_tracks(path: str | Path) -> np.ndarray:
    """Read one track file into a float64 array ``[M, 4]`` (frame, pedestrian, x, y).

    Every non-blank line must hold exactly four whitespace-separated finite numbers, and no
    (frame, pedestrian) pair may appear twice. Rows come back sorted by frame, then pedestrian.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFileError(
            f"{path}: no such track file; run `make data` or point CALIBRATION_DATA "
            "(or paths.data_dir=...) at a folder holding the ETH/UCY files."
        )
    rows: list[tuple[float, float, float, float]] = []
    seen: dict[tuple[float, float], int] = {}
    with path.open(encoding="utf-8-sig") as handle:  # a leading byte-order mark is fine
        for lineno, line in enumerate(handle, start=1):
            fields = line.split()
            if not fields:
                continue
            if len(fields) != 4:
                raise DataFileError(
                    f"{path}:{lineno}: expected 4 columns (frame pedestrian x y), "
                    f"found {len(fields)}: {line.strip()!r}; fix or remove this line."
                )
            try:
                values = tuple(float(f) for f in fields)
            except ValueError:
                raise DataFileError(
                    f"{path}:{lineno}: not a number in {line.strip()!r}; "
                    "every column must be numeric."
                ) from None
            if not all(math.isfinite(v) for v in values):
                raise DataFileError(
                    f"{path}:{lineno}: non-finite value in {line.strip()!r}; "
                    "replace NaN/inf with a measured position or drop the line."
                )
            key = (values[0], values[1])
            if key in seen:
                raise DataFileError(
                    f"{path}:{lineno}: pedestrian {values[1]:g} appears twice in frame "
                    f"{values[0]:g} (first on line {seen[key]}); keep one of the two lines."
                )
            seen[key] = lineno
            rows.append(values)  # type: ignore[arg-type]
    if not rows:
        raise DataFileError(f"{path}: the file holds no observations.")
    tracks = np.asarray(rows, dtype=np.float64)
    return tracks[np.lexsort((tracks[:, 1], tracks[:, 0]))]
