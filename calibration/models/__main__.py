"""``python -m calibration.models --summary``: each architecture's size beside the original's."""

from __future__ import annotations

import argparse

from calibration.models import ARCHITECTURES, build_model, parameter_count

#: Size of each original: VLSTM / SLSTM counted from the layers of the original code
#: (Golchoubian et al.'s, listed beside each count); Social-STGCNN and DSTIGCN as the numbers
#: in their published state_dicts (Social-STGCNN's 7,596 include 33 BatchNorm buffer numbers:
#: 7,563 parameters).
ORIGINAL_SIZES: dict[str, int] = {
    "vlstm": 192 + 99_328 + 645,  # Linear 2→64, LSTMCell(64, 128), Linear 128→5
    "slstm": 192 + 131_136 + 132_096 + 645,  # + Linear 2048→64, LSTMCell(128, 128)
    "social_stgcnn": 7_596,
    "dstigcn": 17_667,
}


def summary() -> str:
    """One line per registered architecture: parameters, state_dict numbers, the original's."""
    lines = [f"{'model':14} {'parameters':>10} {'state_dict':>10} {'original':>9} {'ratio':>6}"]
    for name in ARCHITECTURES:
        model = build_model(name)
        state = sum(t.numel() for t in model.state_dict().values())
        original = ORIGINAL_SIZES.get(name)
        ratio = f"{parameter_count(model) / original:6.3f}" if original else f"{'—':>6}"
        shown = f"{original:9,d}" if original else f"{'—':>9}"
        lines.append(f"{name:14} {parameter_count(model):10,d} {state:10,d} {shown} {ratio}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m calibration.models", description=__doc__)
    parser.add_argument("--summary", action="store_true", help="print the size table")
    args = parser.parse_args(argv)
    if not args.summary:
        parser.error("nothing to do; pass --summary.")
    print(summary())


if __name__ == "__main__":
    main()
