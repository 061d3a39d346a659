"""Rollout figure like the paper's Fig. 6: robot path, pedestrians, predicted 1σ ellipses."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

from calibration.planning.scenarios import Scenario  # noqa: E402
from calibration.planning.simulator import Episode  # noqa: E402


def _ellipse(mean: np.ndarray, cov: np.ndarray, **style) -> Ellipse:
    """The 1σ ellipse of ``N(mean [2], cov [2, 2])``."""
    values, vectors = np.linalg.eigh(cov)
    angle = np.degrees(np.arctan2(vectors[1, 1], vectors[0, 1]))
    width, height = 2 * np.sqrt(np.maximum(values[::-1], 0.0))
    return Ellipse(tuple(mean), width, height, angle=angle, **style)


def plot_rollout(
    scenario: Scenario,
    episode: Episode,
    start: np.ndarray,
    goal: np.ndarray,
    out_stem: str | Path,
    at_steps: Sequence[int] | None = None,
    every_k: int = 3,
) -> list[Path]:
    """Draw ``episode`` in ``scenario``; save ``<out_stem>.pdf`` and ``.png``; return both paths.

    Pedestrians' paths are grey (dot: last position seen). For the control steps ``at_steps``
    (default: first, middle and last executed step) the pedestrians' positions at that frame
    (rings), the predicted means (dashed) and 1σ ellipses of every ``every_k``-th horizon step
    are drawn in one colour per step.
    """
    steps = episode.steps
    if at_steps is None:
        at_steps = sorted({0, steps // 2, max(steps - 1, 0)})
    fig, ax = plt.subplots(figsize=(6, 5))
    seen = scenario.positions[scenario.history : scenario.history + steps + 1]
    for p in range(seen.shape[1]):
        track = seen[:, p]
        if np.any(~np.isnan(track[:, 0])):
            ax.plot(track[:, 0], track[:, 1], color="0.6", lw=1)
            last = track[~np.isnan(track[:, 0])][-1]
            ax.plot(*last, "o", color="0.4", ms=3)
    colours = plt.cm.viridis(np.linspace(0.15, 0.85, max(len(at_steps), 1)))
    for colour, step in zip(colours, at_steps, strict=False):
        if step >= len(episode.predictions):
            continue
        _, mean, cov = episode.predictions[step]
        now = scenario.at(step)
        ax.plot(now[:, 0], now[:, 1], "o", color=colour, ms=4, mfc="none")
        for n in range(len(mean)):
            ax.plot(mean[n, :, 0], mean[n, :, 1], "--", color=colour, lw=0.8)
            for k in range(every_k - 1, mean.shape[1], every_k):
                ax.add_patch(_ellipse(mean[n, k], cov[n, k], fill=False, color=colour, lw=0.6))
        ax.plot(*episode.path[step], "s", color=colour, ms=5, label=f"plan at step {step}")
    ax.plot(episode.path[:, 0], episode.path[:, 1], "-", color="tab:red", lw=2, label="robot")
    ax.plot(*start, "^", color="tab:green", ms=9, label="start")
    ax.plot(*goal, "*", color="tab:orange", ms=13, label="goal")
    ending = episode.outcome + (f" ({episode.timeout_cause})" if episode.timeout_cause else "")
    ax.plot(*episode.path[-1], "X", color="black", ms=8, label=f"end: {ending}")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{episode.scenario} {episode.pair}: {ending}, {steps} steps")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7)
    out_stem = Path(out_stem)
    out_stem.parent.mkdir(parents=True, exist_ok=True)
    paths = [out_stem.parent / f"{out_stem.name}.{ext}" for ext in ("pdf", "png")]
    for path in paths:
        fig.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(fig)
    return paths
