"""A deep ensemble of a cell's seeds: their predictions moment-matched into one Gaussian per
pedestrian and step, scored like a model (the fidelity report's ensemble rows)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from calibration.analysis.tables import IN_DIST
from calibration.planning.predictors import moment_match

ENSEMBLE_COLUMNS = ["dataset", "architecture", "members", "seeds", "metric", "value"]


def ensemble_predictions(predictions: list[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The moment-matched ensemble of several seeds' ``predictions.npz`` of one cell (the same
    windows), as a ``predictions.npz`` of its own: the first's windows (``obs``, ``gt``,
    ``scene``, ...) with the mixture's ``pos_mean [N, 12, 2]`` / ``pos_cov [N, 12, 2, 2]``;
    no displacement Gaussians (a mixture of positions is not the sum of mixed steps)."""
    first = predictions[0]
    for p in predictions[1:]:
        if not (np.array_equal(p["ped_id"], first["ped_id"]) and np.allclose(p["gt"], first["gt"])):
            raise ValueError("the seeds' predictions do not cover the same windows")
    mean, cov = moment_match(
        np.stack([p["pos_mean"] for p in predictions]).astype(np.float64),
        np.stack([p["pos_cov"] for p in predictions]).astype(np.float64),
    )
    kept = {k: np.asarray(v) for k, v in first.items() if not k.startswith("disp_")}
    return kept | {"pos_mean": mean, "pos_cov": cov}


def ensemble_metrics(predictions: list[Mapping[str, np.ndarray]]) -> dict[str, float]:
    """:func:`prediction_metrics` of the moment-matched ensemble (:func:`ensemble_predictions`)
    of several seeds' ``predictions.npz``."""
    return prediction_metrics(ensemble_predictions(predictions))


def prediction_metrics(prediction: Mapping[str, np.ndarray]) -> dict[str, float]:
    """ADE, FDE, ΔESV₁..₃, mean |ΔESV| and NLL (position space) of one ``predictions.npz``
    (``pos_mean [N, 12, 2]``, ``pos_cov [N, 12, 2, 2]``, ``gt [N, 12, 2]``)."""
    import torch

    from calibration.losses import NLLLoss
    from calibration.metrics.esv import delta_esv

    mean = prediction["pos_mean"].astype(np.float64)
    cov = prediction["pos_cov"].astype(np.float64)
    gt = prediction["gt"].astype(np.float64)
    errors = np.linalg.norm(mean - gt, axis=-1)  # [N, 12]
    t = {k: torch.as_tensor(v) for k, v in (("mean", mean), ("cov", cov), ("gt", gt))}
    esv = {k: float(v) for k, v in delta_esv(t["mean"], t["cov"], t["gt"]).items()}
    lead = (1, *gt.shape[:-1])  # the loss's [B, N, T] with the windows as one batch
    nll = float(
        NLLLoss()(
            t["mean"].reshape(*lead, 2),
            t["cov"].reshape(*lead, 2, 2),
            t["gt"].reshape(*lead, 2),
            torch.ones(lead, dtype=torch.bool),
        )
    )
    return {
        "ADE": float(errors.mean()),
        "FDE": float(errors[:, -1].mean()),
        "dESV1": esv["desv_1"],
        "dESV2": esv["desv_2"],
        "dESV3": esv["desv_3"],
        "mean_abs_dESV": esv["mean_abs_desv"],
        "nll": nll,
    }


def ensemble_rows(runs: pd.DataFrame, loss: str = "nll") -> pd.DataFrame:
    """``ENSEMBLE_COLUMNS``: per in-distribution (dataset, architecture) with at least two
    seeds of ``loss`` whose predictions are on disk, their moment-matched ensemble."""
    mine = runs[
        (runs["loss"] == loss)
        & (runs["split"] == IN_DIST)
        & runs["side_of"].isna()
        & runs["predictions"].notna()
    ]
    out = []
    for (dataset, arch), group in mine.groupby(["dataset", "arch"], sort=True):
        files = [Path(p) for p in group["predictions"] if Path(p).is_file()]
        if len(files) < 2:
            continue
        metrics = ensemble_metrics([dict(np.load(f)) for f in files])
        seeds = ",".join(sorted(group["seed"], key=int))
        out += [
            {
                "dataset": dataset,
                "architecture": arch,
                "members": len(files),
                "seeds": seeds,
                "metric": k,
                "value": v,
            }
            for k, v in metrics.items()
        ]
    return pd.DataFrame(out, columns=ENSEMBLE_COLUMNS)
