"""MLflow runs → tidy DataFrames → the paper's LaTeX tables, figures and ``reports/README.md``.

The only package that queries MLflow. Entry: :func:`write_report` (``python -m
calibration.report``); pieces: :mod:`.runs` (query, exclusions), :mod:`.tables` (Tables
II–IV, appendix, ours vs the paper), :mod:`.figures` (Figs. 3–6), :mod:`.readme` (claims).
"""

from calibration.analysis.build import write_report

__all__ = ["write_report"]
