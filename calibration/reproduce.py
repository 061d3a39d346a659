"""``make reproduce``: the paper's whole study, then the report, from tracked runs.

``python -m calibration.reproduce [profile=quick|paper] [seeds=0|0,1,2] [-v] [<override> ...]``
runs the experiment sweeps in order (Table III first: it plans; the later tables reuse its
cells), the profile's budget checks (``reproduce.budget_checks``: budgeted cells again at their
full epochs) and the trainings of its readings (``reproduce.readings``), one cell at a time on
each of ``CALIBRATION_JOBS`` (2) slots in the order listed (longest first pays), the readings'
side evaluations (``reproduce.side_readings``: ``python -m calibration.readings``), then
``python -m calibration.report``, and prints the projected wall time of the
``paper`` profile on this machine from the measured per-batch training times. Re-running
skips finished cells and resumes interrupted ones. Each cell prints a start and an end line
(its metrics, the sweep's progress and time left); ``-v`` (= ``verbose=true``) prints
everything else too. Other arguments go to every sweep (e.g. ``hydra/launcher=slurm``,
``trainer=gpu``).
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> None:
    from calibration.experiments.stages import reproduce

    reproduce(sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    main()
