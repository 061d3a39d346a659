"""``python -m calibration.data.download``: fill the data folder and verify every file.

The source is a URL (files fetched as ``<source>/<part>/<file>``) or a local folder with the
same layout; every file is checked against the SHA-256 sums pinned in this package.
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import sys
import urllib.request
from pathlib import Path

SUMS_FILE = Path(__file__).with_name("SHA256SUMS")
UPSTREAM = "https://raw.githubusercontent.com/abduallahmohamed/Social-STGCNN/master/datasets/raw"


def pinned_sums() -> dict[str, str]:
    """Relative path → SHA-256 of every ETH/UCY file."""
    sums = {}
    for line in SUMS_FILE.read_text().splitlines():
        digest, name = line.split()
        sums[name.removeprefix("./")] = digest
    return sums


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def fetch(source: str, relative: str, dest: Path) -> None:
    """Copy or download one file to ``dest`` (atomically)."""
    tmp = dest.with_suffix(".part")
    if Path(source).is_dir():
        shutil.copyfile(Path(source) / relative, tmp)
    else:
        with urllib.request.urlopen(f"{source.rstrip('/')}/{relative}", timeout=60) as resp:
            tmp.write_bytes(resp.read())
    tmp.replace(dest)


def download(source: str, dest: Path) -> list[str]:
    """Fill ``dest`` from ``source``; returns the files fetched. Raises on any bad sum."""
    fetched = []
    for relative, digest in pinned_sums().items():
        target = dest / relative
        if target.is_file() and sha256(target) == digest:
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            fetch(source, relative, target)
        except OSError as err:
            raise SystemExit(
                f"could not get {relative} from {source} ({err}); without internet, set "
                "DATA_SOURCE=<folder holding all_data/, train/, val/> (make data DATA_SOURCE=...)."
            ) from None
        if sha256(target) != digest:
            target.unlink()
            raise SystemExit(f"{relative} from {source} fails its SHA-256 check; not kept.")
        fetched.append(relative)
    shutil.copyfile(SUMS_FILE, dest / "SHA256SUMS")
    return fetched


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--source", default=UPSTREAM, help="URL or local folder")
    parser.add_argument("--dest", default="data/eth_ucy", type=Path)
    args = parser.parse_args(argv)
    fetched = download(args.source or UPSTREAM, args.dest)
    print(f"{args.dest}: {len(pinned_sums())} files verified ({len(fetched)} fetched).")


if __name__ == "__main__":
    sys.exit(main())
