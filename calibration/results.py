"""``python -m calibration.results export|import|check [profile=quick] [<override> ...]``: the
results record (:mod:`calibration.records`) of one profile, ``paths.results_dir/<profile>``.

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
    from calibration.config import compose_config
    from calibration.records import export_profile, load_into_store, load_records, results_dir

    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] not in ACTIONS:
        print(
            f"error: give one of {', '.join(ACTIONS)} first, e.g. `python -m "
            "calibration.results check profile=fidelity`.",
            file=sys.stderr,
        )
        sys.exit(1)
    action, overrides = args[0], args[1:]
    try:
        cfg = compose_config("report", overrides)
    except Exception as err:  # noqa: BLE001 - Hydra's own message names the override
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    folder = results_dir(cfg, cfg.profile.name)
    refused = 0
    if action == "export":
        paths = cfg.paths
        written = export_profile(
            str(paths.tracking_uri), paths.mlflow_experiment, cfg.profile.name, folder
        )
        print(f"results record {folder}: {len(written)} cell(s) written")
    elif action == "import":
        for line in load_into_store(cfg) or [f"no results record at {folder}"]:
            refused += line.startswith("error:")
            print(line)
    else:
        loaded = load_records(folder)
        print(
            f"results record {folder}: {len(loaded.records)} usable, {len(loaded.stale)} stale, "
            f"{len(loaded.refused)} refused"
        )
        for cell, why in loaded.stale:
            print(f"stale record {cell} (not counted): {why}")
        for message in loaded.refused:
            print(f"error: {message}")
        refused = len(loaded.refused)
    sys.exit(1 if refused else 0)


if __name__ == "__main__":
    main()
