"""Which scene files make up each dataset, and where each lies under the data root.

The data root itself is the config value ``paths.data_dir``: ``CALIBRATION_DATA`` when set,
else ``data/eth_ucy`` (``configs/paths/default.yaml``).
"""

from __future__ import annotations

from pathlib import Path

#: The paper's four datasets, plus zara1 / zara2 for the conventional five-split protocol.
DATASETS: dict[str, tuple[str, ...]] = {
    "eth": ("biwi_eth",),
    "hotel": ("biwi_hotel",),
    "univ": ("students001", "students003"),
    "zara": ("crowds_zara01", "crowds_zara02"),
    "zara1": ("crowds_zara01",),
    "zara2": ("crowds_zara02",),
}
#: Scenes used only as optional extra training data (off by default).
EXTRA_SCENES: tuple[str, ...] = ("uni_examples", "crowds_zara03")
#: The paper's four-dataset leave-one-out universe.
PAPER_DATASETS: tuple[str, ...] = ("eth", "hotel", "univ", "zara")
#: The conventional five-split leave-one-out universe (Social-STGCNN, DSTIGCN weights).
FIVE_SPLITS: tuple[str, ...] = ("eth", "hotel", "univ", "zara1", "zara2")


def scenes_of(dataset: str) -> tuple[str, ...]:
    """Scene file stems of ``dataset``; a clear error for an unknown name."""
    if dataset not in DATASETS:
        raise ValueError(
            f"unknown dataset {dataset!r}; choose one of {sorted(DATASETS)} (data=<name>)."
        )
    return DATASETS[dataset]


def scene_file(data_dir: str | Path, scene: str, part: str = "all_data") -> Path:
    """Path of one scene's file: ``part`` is ``all_data``, ``train`` or ``val``."""
    suffix = "" if part == "all_data" else f"_{part}"
    return Path(data_dir) / part / f"{scene}{suffix}.txt"
