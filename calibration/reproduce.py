"""``make reproduce``: train + evaluate one model on one dataset (quick profile by default).

Extra arguments are Hydra overrides for training, e.g.
``python -m calibration.reproduce model=vlstm loss=nll data=eth profile=paper``.
"""

from __future__ import annotations

import sys

from calibration.config import compose_config

DEFAULT = ["model=vlstm", "loss=cdf", "data=zara", "split=in_distribution", "profile=quick"]


def reproduce(overrides: list[str]) -> dict[str, float]:
    from calibration.evaluate import evaluate
    from calibration.train import train

    run = train(compose_config("train", DEFAULT + overrides))
    return evaluate(compose_config("evaluate", [f"ckpt={run['ckpt_best']}"]))


def main() -> None:
    try:
        reproduce(sys.argv[1:])
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
