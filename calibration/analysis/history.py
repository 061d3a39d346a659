"""Per-epoch validation metrics of the usable runs, from their MLflow metric histories.

Lightning logs ``val/*`` once per validation epoch (``Forecaster.on_validation_epoch_end``) at
the step of the optimiser steps taken so far, and an ``epoch`` metric at the same steps; an
entry's epoch is the ``epoch`` logged at its step (the entries' order where no step has one).
A resumed run that logged an epoch twice keeps its latest entry.
"""

from __future__ import annotations

import pandas as pd

from calibration.analysis.tables import IN_DIST

VAL_KEY = "val/mean_abs_desv"
RUN_COLUMNS = ["run_id", "arch", "loss", "dataset", "split", "seed"]
HISTORY_COLUMNS = [*RUN_COLUMNS, "epoch", "value"]


def epoch_values(client, run_id: str, key: str) -> pd.DataFrame:
    """``epoch``, ``value`` of ``key`` in run ``run_id``, one row per epoch, in order."""
    entries = sorted(client.get_metric_history(run_id, key), key=lambda m: (m.step, m.timestamp))
    if not entries:
        return pd.DataFrame(columns=["epoch", "value"])
    at_step = {m.step: int(m.value) for m in client.get_metric_history(run_id, "epoch")}
    if all(m.step in at_step for m in entries):
        epochs = [at_step[m.step] for m in entries]
    else:
        epochs = list(range(len(entries)))
    frame = pd.DataFrame({"epoch": epochs, "value": [m.value for m in entries]})
    return frame.drop_duplicates("epoch", keep="last").sort_values("epoch", ignore_index=True)


def val_history(
    tracking_uri: str,
    runs: pd.DataFrame,
    key: str = VAL_KEY,
    losses: tuple[str, ...] = ("nll", "cdf"),
    split: str = IN_DIST,
) -> pd.DataFrame:
    """``HISTORY_COLUMNS``: ``key`` per epoch of the ``runs`` rows with ``losses`` and ``split``."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    chosen = runs[runs["loss"].isin(losses) & (runs["split"] == split)]
    frames = [
        epoch_values(client, run["run_id"], key).assign(**{c: run[c] for c in RUN_COLUMNS})
        for _, run in chosen.iterrows()
    ]
    frames = [f for f in frames if len(f)]
    if not frames:
        return pd.DataFrame(columns=HISTORY_COLUMNS)
    return pd.concat(frames, ignore_index=True)[HISTORY_COLUMNS]
