"""The paper's Figs. 3–6 from the usable runs' predictions and planner outputs, and the
validation mean |ΔESV| per epoch from their MLflow histories (matplotlib Agg).

Each figure draws what its inputs allow and logs the inputs it lacks; a figure with nothing
to draw is skipped (:class:`Skipped`, with the reason). Where a cell has several seeds, the
run with the lowest seed is drawn.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from calibration.analysis.history import VAL_KEY  # noqa: E402
from calibration.analysis.provenance import Provenance, save_figure  # noqa: E402
from calibration.analysis.runs import cell_name  # noqa: E402
from calibration.analysis.tables import (  # noqa: E402
    ARCH_LABEL,
    ARCHS,
    DATASET_LABEL,
    DATASETS,
    IN_DIST,
    method_label,
)
from calibration.planning import rollout_stem

log = logging.getLogger(__name__)
LOSS_COLOUR = {"nll": "tab:blue", "mhd": "tab:orange", "cdf": "tab:green"}
D2_CLIP, D2_PLOT = 12.0, 10.0  # χ²₂ CDF at 10 is 0.993; clipping above 12 leaves [0, 10] as is
ESTIMATE_MAX = 20_000  # distances fed to the KDE estimate (its error from subsampling < 0.01)


class Skipped(Exception):
    """A figure had none of its inputs; the message says which."""


def _run(runs: pd.DataFrame, arch: str, loss: str, dataset: str, split: str = IN_DIST):
    """The usable run of a cell with the lowest seed, or None."""
    rows = runs[
        (runs["arch"] == arch)
        & (runs["loss"] == loss)
        & (runs["dataset"] == dataset)
        & (runs["split"] == split)
    ]
    if rows.empty:
        return None
    return rows.iloc[np.argsort(pd.to_numeric(rows["seed"], errors="coerce").to_numpy())[0]]


def _inputs(runs: pd.DataFrame, arch: str, dataset: str, losses, tag: str) -> dict:
    """``{loss: (run row, path of its tag)}`` for the losses that have the file; logs the rest."""
    found = {}
    for loss in losses:
        row = _run(runs, arch, loss, dataset)
        path = row.get(tag) if row is not None else None
        if row is None:
            log.warning("no usable run of %s/%s/%s/%s for a figure", arch, loss, dataset, IN_DIST)
        elif not isinstance(path, str) or not Path(path).exists():
            log.warning(
                "run %s (%s): tag %s = %r is no existing path",
                row["run_id"],
                cell_name(row),
                tag,
                path,
            )
        else:
            found[loss] = (row, Path(path))
    return found


def mahalanobis_sq(pred: Mapping[str, np.ndarray]) -> np.ndarray:
    """Squared Mahalanobis distances ``[P · 12]`` of ``gt`` under (``pos_mean``, ``pos_cov``)."""
    import torch

    from calibration.core.gaussian import Gaussian2D

    gauss = Gaussian2D(
        torch.as_tensor(pred["pos_mean"], dtype=torch.float64),
        torch.as_tensor(pred["pos_cov"], dtype=torch.float64),
    )
    return gauss.mahalanobis_sq(torch.as_tensor(pred["gt"], dtype=torch.float64)).numpy().ravel()


def sigma_ellipses(mean: np.ndarray, cov: np.ndarray, points: int = 49) -> np.ndarray:
    """1σ ellipses ``[..., points, 2]`` of Gaussians ``mean [..., 2]``, ``cov [..., 2, 2]``:
    mean + L (cos t, sin t) with L the Cholesky factor."""
    import torch

    from calibration.core.gaussian import Gaussian2D

    chol = Gaussian2D(torch.as_tensor(mean), torch.as_tensor(cov)).cholesky().numpy()
    t = np.linspace(0, 2 * np.pi, points)
    circle = np.stack([np.cos(t), np.sin(t)])  # [2, points]
    return mean[..., None, :] + np.swapaxes(chol @ circle, -1, -2)


def cdf_figure(runs: pd.DataFrame, opts: Mapping, stem: Path, prov: Provenance) -> list[Path]:
    """Fig. 3: empirical (solid) and estimated (faint) CDFs of d² against χ²₂.

    The estimate (the loss's KDE) sees a fixed random subset of ``ESTIMATE_MAX`` distances,
    which bounds its memory; the empirical CDF uses all of them."""
    import torch

    from calibration.losses import estimated_cdf

    found = _inputs(runs, opts["arch"], opts["dataset"], opts["losses"], "predictions")
    if not found:
        raise Skipped(f"no predictions of {opts['arch']} on {opts['dataset']}")
    fig, ax = plt.subplots(figsize=(5, 3.5))
    grid = np.linspace(0, D2_PLOT, 1001)
    ax.plot(grid, 1 - np.exp(-grid / 2), "k--", lw=1.2, label=r"$\chi^2_2$")
    for loss, (_, path) in found.items():
        d2 = np.sort(mahalanobis_sq(np.load(path)))
        label, colour = method_label(opts["arch"], loss), LOSS_COLOUR[loss]
        empirical = np.searchsorted(d2, grid, side="right") / d2.size  # exact, at the grid
        ax.plot(grid, empirical, color=colour, lw=1.2, label=label)
        subset = np.random.default_rng(0).permutation(d2)[:ESTIMATE_MAX]
        centres, cdf = estimated_cdf(torch.from_numpy(np.minimum(subset, D2_CLIP)))
        ax.plot(centres.numpy(), cdf.numpy(), color=colour, lw=4, alpha=0.3)
    ax.set(
        xlim=(0, D2_PLOT),
        ylim=(0, 1.01),
        xlabel="squared Mahalanobis distance $d^2$",
        ylabel="CDF",
        title=f"{ARCH_LABEL[opts['arch']]} on {DATASET_LABEL[opts['dataset']]}",
    )
    ax.legend(loc="lower right", fontsize=8)
    return _save(fig, stem, prov)


def difference_figure(cells: pd.DataFrame, stem: Path, prov: Provenance) -> list[Path]:
    """Fig. 4: per dataset and architecture, cdf − nll of mean|ΔESV| and of ADE (Table III
    cells); the ΔESV bar hatched where the cdf model had the higher planning success rate."""
    columns = ["dataset", "architecture", "loss", "metric", "mean"]
    value = {(d, a, lo, m): v for d, a, lo, m, v in cells[columns].itertuples(index=False)}
    fig, axes = plt.subplots(1, len(DATASETS), figsize=(3.2 * len(DATASETS), 3))
    drawn, width = 0, 0.38
    for letter, ax, dataset in zip("abcd", axes, DATASETS, strict=True):
        for i, arch in enumerate(ARCH_LABEL):
            pair = {
                (loss, m): value.get((dataset, arch, loss, m), np.nan)
                for loss in ("nll", "cdf")
                for m in ("mean_abs_dESV", "ADE", "SR")
            }
            if not np.all(np.isfinite(list(pair.values()))):
                log.warning(
                    "Fig. 4 leaves out %s on %s: no mean_abs_dESV, ADE and SR of both nll and cdf",
                    arch,
                    dataset,
                )
                continue
            higher_sr = pair["cdf", "SR"] > pair["nll", "SR"]
            ax.bar(
                i - width / 2,
                pair["cdf", "mean_abs_dESV"] - pair["nll", "mean_abs_dESV"],
                width,
                color="tab:purple",
                edgecolor="k",
                hatch="//" if higher_sr else None,
            )
            ax.bar(
                i + width / 2,
                pair["cdf", "ADE"] - pair["nll", "ADE"],
                width,
                color="tab:gray",
                edgecolor="k",
            )
            drawn += 1
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xticks(range(len(ARCH_LABEL)), list(ARCH_LABEL.values()), rotation=30, fontsize=7)
        ax.set_title(f"({letter}) {DATASET_LABEL[dataset]}")
    if not drawn:
        plt.close(fig)
        raise Skipped("no architecture has Table III cells of both nll and cdf")
    axes[0].set_ylabel("cdf − nll")
    axes[-1].legend(
        handles=[
            Patch(
                facecolor="tab:purple", edgecolor="k", label=r"$\Delta\,\overline{|\Delta ESV|}$"
            ),
            Patch(facecolor="tab:gray", edgecolor="k", label=r"$\Delta$ ADE [m]"),
            Patch(facecolor="white", edgecolor="k", hatch="//", label="cdf: higher SR"),
        ],
        fontsize=7,
        loc="best",
    )
    return _save(fig, stem, prov)


def _choose_scene(preds: list[Mapping[str, np.ndarray]], scene: int | None, max_peds: int) -> tuple:
    """The (scene_source, scene_start_frame) to draw: ``scene`` (a window index) or, among
    the windows of every file, the first with the most pedestrians up to ``max_peds``."""
    windows = [
        list(zip(p["scene_source"].tolist(), p["scene_start_frame"].tolist(), strict=True))
        for p in preds
    ]
    common = set.intersection(*map(set, windows))
    if scene is not None:
        hit = np.flatnonzero(preds[0]["scene"] == scene)
        key = windows[0][hit[0]] if hit.size else None
        if key not in common:
            raise Skipped(f"window {scene} is not among every run's predicted windows")
        return key
    counts = {k: n for k, n in Counter(windows[0]).items() if k in common}
    if not counts:
        raise Skipped("the runs' predictions share no window")
    fitting = [k for k in counts if counts[k] <= max_peds]
    return max(fitting, key=counts.get) if fitting else min(counts, key=counts.get)


def trajectory_figure(
    runs: pd.DataFrame, opts: Mapping, stem: Path, prov: Provenance
) -> list[Path]:
    """Fig. 5: observed, true and predicted trajectories with 1σ ellipses, one panel per loss."""
    found = _inputs(runs, opts["arch"], opts["dataset"], opts["losses"], "predictions")
    if not found:
        raise Skipped(f"no predictions of {opts['arch']} on {opts['dataset']}")
    preds = {loss: np.load(path) for loss, (_, path) in found.items()}
    source, start = _choose_scene(list(preds.values()), opts.get("scene"), opts["max_peds"])
    log.info("Fig. 5 shows window %s from frame %s", source, start)
    fig, axes = plt.subplots(
        1, len(preds), figsize=(4.2 * len(preds), 4), squeeze=False, sharex=True, sharey=True
    )
    for letter, ax, (loss, pred) in zip("abcdef", axes[0], preds.items(), strict=False):
        peds = np.flatnonzero(
            (pred["scene_source"] == source) & (pred["scene_start_frame"] == start)
        )
        peds = peds[np.argsort(pred["ped_id"][peds])]
        colour = LOSS_COLOUR[loss]
        for p in peds:
            ax.plot(*pred["obs"][p].T, "k.-", lw=1, ms=3)
            ax.plot(*pred["gt"][p].T, "--", color="0.5", lw=1)
            ax.plot(*pred["pos_mean"][p].T, "-", color=colour, lw=1.2)
        ellipses = sigma_ellipses(pred["pos_mean"][peds], pred["pos_cov"][peds]).reshape(-1, 49, 2)
        ax.add_collection(LineCollection(ellipses, colors=colour, linewidths=0.5, alpha=0.6))
        desv = found[loss][0].get("test/desv_1", np.nan)
        ax.set_title(
            f"({letter}) {method_label(opts['arch'], loss)}, $\\Delta ESV_1$ = {desv:.3f}",
            fontsize=9,
        )
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x [m]")
    axes[0, 0].set_ylabel("y [m]")
    fig.suptitle(
        f"{DATASET_LABEL[opts['dataset']]}: {source}, frame {start} "
        "(black: observed, grey: true, colour: mean and 1σ)",
        fontsize=9,
    )
    return _save(fig, stem, prov)


def _outcomes(plan_dir: Path) -> dict[str, str]:
    """``{rollout figure stem: outcome}`` from the planner's ``episodes.csv`` (if any)."""
    path = plan_dir / "episodes.csv"
    if not path.is_file():
        return {}
    episodes = pd.read_csv(path, usecols=["scenario", "pair", "outcome"])
    return {
        rollout_stem(scenario, pair): outcome
        for scenario, pair, outcome in episodes.itertuples(index=False)
    }


def rollout_figure(runs: pd.DataFrame, opts: Mapping, stem: Path, prov: Provenance) -> list[Path]:
    """Fig. 6: the planner's rollout figures (``<plan_dir>/rollout_<scenario>_<pair>.png``) of one
    scenario side by side. Default scenario: the first where the last of ``losses`` (cdf)
    succeeded and the first (nll) did not, else the first one all have."""
    losses = opts["losses"]
    found = _inputs(runs, opts["arch"], opts["dataset"], losses, "plan_dir")
    if len(found) < len(losses):
        raise Skipped(f"no planner folder of every one of {list(losses)}")
    images = {loss: {p.stem: p for p in path.glob("*.png")} for loss, (_, path) in found.items()}
    common = sorted(set.intersection(*(set(i) for i in images.values())))
    wanted = opts.get("scenario")
    if wanted:
        prefix = rollout_stem(wanted, "")
        common = [s for s in common if s == wanted or s.startswith(prefix)]
    if not common:
        of = f" of {wanted}" if wanted else ""
        raise Skipped(f"the planner folders share no rollout figure{of}")
    outcome = {loss: _outcomes(path) for loss, (_, path) in found.items()}
    contrast = [
        s
        for s in common
        if outcome[losses[-1]].get(s) == "success"
        and outcome[losses[0]].get(s) not in (None, "success")
    ]
    chosen = (contrast or common)[0]
    log.info("Fig. 6 shows %s (%s)", chosen, "cdf won, nll did not" if contrast else "first shared")
    fig, axes = plt.subplots(1, len(losses), figsize=(5 * len(losses), 4.5), squeeze=False)
    for letter, ax, loss in zip("abcdef", axes[0], losses, strict=False):
        ax.imshow(plt.imread(images[loss][chosen]))
        ax.set_axis_off()
        result = outcome[loss].get(chosen, "outcome unknown")
        ax.set_title(f"({letter}) {method_label(opts['arch'], loss)}: {result}", fontsize=9)
    fig.suptitle(f"{DATASET_LABEL[opts['dataset']]}, scenario {chosen}", fontsize=9)
    return _save(fig, stem, prov)


def history_figure(history: pd.DataFrame, stem: Path, prov: Provenance) -> list[Path]:
    """Validation mean |ΔESV| per epoch, NLL beside CDF: one panel per architecture (rows) and
    dataset (columns) with a history (``history.HISTORY_COLUMNS`` rows); the mean over seeds,
    shaded from the lowest to the highest seed where there are several."""
    if history.empty:
        raise Skipped(f"no in-distribution NLL or CDF run has a {VAL_KEY} history")
    archs = [a for a in ARCHS if a in set(history["arch"])]
    datasets = [d for d in DATASETS if d in set(history["dataset"])]
    fig, axes = plt.subplots(
        len(archs),
        len(datasets),
        figsize=(3 * len(datasets), 2.3 * len(archs)),
        squeeze=False,
        sharey=True,
    )
    for (arch, dataset), cell in history.groupby(["arch", "dataset"]):
        ax = axes[archs.index(arch), datasets.index(dataset)]
        for loss in ("nll", "cdf"):
            runs = cell[cell["loss"] == loss]
            if runs.empty:
                continue
            per = runs.groupby("epoch")["value"].agg(["mean", "min", "max"])
            epoch = per.index.to_numpy() + 1
            seeds = runs["seed"].nunique()
            label = f"{loss.upper()} ({seeds})"
            ax.plot(epoch, per["mean"], color=LOSS_COLOUR[loss], lw=1, label=label)
            if seeds > 1:
                ax.fill_between(epoch, per["min"], per["max"], color=LOSS_COLOUR[loss], alpha=0.2)
        ax.set_title(f"{ARCH_LABEL[arch]}, {DATASET_LABEL[dataset]}", fontsize=8)
        ax.legend(fontsize=6, title="loss (seeds)", title_fontsize=6)
    for column in axes.T:
        drawn = [ax for ax in column if ax.has_data()]
        drawn[-1].set_xlabel("epoch")
        for ax in column:
            if not ax.has_data():
                ax.set_axis_off()
    for ax in axes[:, 0]:
        ax.set_ylabel(r"val. $\overline{|\Delta ESV|}$")
    return _save(fig, stem, prov)


def _save(fig, stem: Path, prov: Provenance) -> list[Path]:
    fig.tight_layout()
    try:
        return save_figure(fig, stem, prov)
    finally:
        plt.close(fig)


def write_figures(
    runs: pd.DataFrame,
    table3: pd.DataFrame,
    opts: Mapping,
    out_dir: Path,
    prov: Provenance,
    history: pd.DataFrame | None = None,
) -> tuple[list[Path], dict[str, str]]:
    """Figs. 3–6 and, from ``history`` (:func:`calibration.analysis.history.val_history`),
    the validation mean |ΔESV| per epoch into ``out_dir`` (PDF + PNG); returns the paths and
    ``{figure: why skipped}``."""
    history = pd.DataFrame(columns=["arch", "dataset"]) if history is None else history
    makers = {
        "fig3_cdf": lambda stem: cdf_figure(runs, opts["cdf"], stem, prov),
        "fig4_differences": lambda stem: difference_figure(table3, stem, prov),
        "fig5_trajectories": lambda stem: trajectory_figure(runs, opts["trajectories"], stem, prov),
        "fig6_rollouts": lambda stem: rollout_figure(runs, opts["rollouts"], stem, prov),
        "val_desv_per_epoch": lambda stem: history_figure(history, stem, prov),
    }
    paths, skipped = [], {}
    for name, make in makers.items():
        try:
            paths += make(out_dir / name)
        except Skipped as why:
            skipped[name] = str(why)
            for ext in ("pdf", "png"):  # no stale figure from an earlier report
                (out_dir / f"{name}.{ext}").unlink(missing_ok=True)
            log.warning("figure %s skipped: %s", name, why)
    return paths, skipped
