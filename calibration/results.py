"""``python -m calibration.results export|import|check [profile=quick] [<override> ...]``: the
results record (:mod:`calibration.experiments.record`) of one profile,
``paths.results_dir/<profile>``.

- ``export``: write the record of every finished study cell of the profile in the store
  (``paths.tracking_uri``), e.g. a cluster's or another checkout's;
- ``import``: recreate the record's cells in the store (what ``report`` and ``reproduce`` do
  first), listing stale and refused records;
- ``check``: read every record (hashes, keys, commits, cell keys) and list what would not load.

The exit code is 1 when a record is refused, 0 otherwise.
"""

from __future__ import annotations

import sys

ACTIONS = ("export", "import", "check")


def main(argv: list[str] | None = None) -> None:
    from calibration.core.config import compose_config
    from calibration.experiments.record import run_action

    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] not in ACTIONS:
        print(
            f"error: give one of {', '.join(ACTIONS)} first, e.g. `python -m "
            "calibration.results check profile=fidelity`.",
            file=sys.stderr,
        )
        sys.exit(1)
    try:
        cfg = compose_config("report", args[1:])
    except Exception as err:  # noqa: BLE001 - Hydra's own message names the override
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    sys.exit(run_action(args[0], cfg))


if __name__ == "__main__":
    main()
