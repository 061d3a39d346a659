"""MLflow runs → tidy DataFrames → the paper's tables (LaTeX, Markdown, CSV), the claims and
their statistics, figures and ``reports/<profile>/README.md``.

Entry: :func:`write_report` (``python -m calibration.report``); pieces: :mod:`.runs` (query,
exclusions), :mod:`.tables` (Tables II–IV, appendix, ours vs the paper), :mod:`.readme`
(claims, the README), :mod:`.noise`, :mod:`.verdicts` and :mod:`.shift` (verdicts over seeds,
every statistic from :mod:`.stats`), :mod:`.ensemble` (the seeds' deep ensemble),
:mod:`.choices` (the paper's open choices), :mod:`.figures` (Figs. 3–6).
"""

from calibration.analysis.build import write_report

__all__ = ["write_report"]
