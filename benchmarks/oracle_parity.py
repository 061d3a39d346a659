"""Oracle parity: the original Social-STGCNN and DSTIGCN, trained on our windows, scored by ours.

Each run imports the original training code from a checkout given on the command line (the code
stays outside this repository), replaces only its data feeding, and keeps its loop and
hyper-parameters: the scenes of our ``build_split`` (in-distribution cut) fill the original's
``TrajectoryDataset`` (its own ``__getitem__``, its own ``seq_to_graph`` graphs, its own
``DataLoader`` settings), then the original script trains (one scene a forward, the loss summed
over 128 scenes and divided by 128, the best validation loss saved as ``val_best.pth``). That
checkpoint is scored on our test windows by :func:`calibration.forecasting.scoring.score`, the
original network's raw output read as our models' (``Gaussian2D.from_raw``), scored with the run's
seed as our cells are.

- Social-STGCNN (abduallahmohamed/Social-STGCNN at 333d3a5): ``train.py`` run as a script with
  ``train.sh``'s arguments (SGD lr 0.01, StepLR 150 × 0.2, 250 epochs); scored in eval mode, as
  its ``test.py``.
- DSTIGCN (Chenwangxing/DSTIGCN_Master at 32a6dd9): ``train.main`` with its defaults (Adam lr 0.01,
  weight decay 1e-4, clipping 10, MultiStepLR 50/100 × 0.5, 100 epochs); scored with the network
  its ``test-Lhs.py`` builds (``dropout=0``; the always-on ``F.dropout(p=0.1)`` stays).

Shims, applied at run time and never in the checkout: ``networkx.from_numpy_matrix`` (removed in
networkx 3.0) is ``from_numpy_array``; the runs use the CPU: ``Tensor.cuda`` / ``Module.cuda``
return their object and DSTIGCN's ``train.py`` builds its ``device='cuda'`` identity matrices on
the CPU. Seeds: ``random``, ``numpy`` and ``torch`` are seeded with the run's
seed before the original code runs (it seeds nothing itself).

Usage: ``CALIBRATION_DATA=<eth_ucy> OMP_NUM_THREADS=1 PYTHONPATH=$PWD python
benchmarks/oracle_parity.py --stgcnn <checkout> --dstigcn <checkout> [--datasets eth,hotel]
[--seeds 0-5] [--out docs/tables/oracle_parity.csv]``. Rows already in ``--out`` are skipped;
each finished run appends its row (``train_s``: its training time in seconds).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import functools
import importlib
import os
import random
import runpy
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
import torch
from torch import Tensor, nn

from calibration import OBS_LEN, PRED_LEN
from calibration.core.gaussian import Gaussian2D
from calibration.data.splits import build_split
from calibration.data.windows import SceneSet
from calibration.forecasting.scoring import score

COLUMNS = ("model", "dataset", "seed", "source", "ade", "fde", "desv1", "desv2", "desv3")
COLUMNS += ("mean_abs_desv", "epoch", "train_s")
#: The original modules: imported from the checkout, dropped from ``sys.modules`` after a run.
MODULES = ("utils", "model", "metrics", "train")


@dataclass(frozen=True)
class Original:
    """A public code base: where it lives, and a line of its ``model.py`` that identifies it."""

    name: str
    repo: str
    commit: str
    marker: str

    def check(self, checkout: Path, option: str) -> Path:
        """``checkout``, or a one-line exit naming the repository and commit."""
        model = checkout / "model.py"
        if not (checkout / "train.py").is_file() or self.marker not in _text(model):
            raise SystemExit(
                f"{option} {checkout}: no {self.name} code there (train.py, model.py with "
                f"'{self.marker}'); pass a checkout of https://github.com/{self.repo} at commit "
                f"{self.commit}."
            )
        return checkout


STGCNN = Original(
    "Social-STGCNN", "abduallahmohamed/Social-STGCNN", "333d3a5", "class social_stgcnn"
)
DSTIGCN = Original("DSTIGCN", "Chenwangxing/DSTIGCN_Master", "32a6dd9", "class TrajectoryModel")


def _text(path: Path) -> str:
    return path.read_text(errors="replace") if path.is_file() else ""


def window_tensors(positions: np.ndarray) -> tuple[Tensor, Tensor]:
    """Positions ``[n, T, 2]`` → the original loader's ``seq`` and ``rel``, both ``[n, 2, T]``
    float32: absolute positions, and per-frame displacements with 0 at the first frame.

    As that loader: positions rounded to 4 decimals in float64, displacements taken in float64,
    both cast to float32 after. So two pedestrians whose steps are equal in the file's decimals
    get equal displacements, and the graph weight 1 / ‖Δ‖ between them is the original's 0.
    """
    seq = np.around(positions.astype(np.float64), decimals=4).transpose(0, 2, 1)
    rel = np.zeros_like(seq)
    rel[:, :, 1:] = seq[:, :, 1:] - seq[:, :, :-1]
    return torch.from_numpy(seq).float(), torch.from_numpy(rel).float()


def original_dataset(cls: type, utils: ModuleType, scenes: SceneSet, graphs: Callable) -> object:
    """The original's ``TrajectoryDataset`` class ``cls`` holding ``scenes``: its attributes as its
    ``__init__`` leaves them (``utils``: the original's module; ``graphs(utils, data)``: its graph
    lists by name)."""
    data = cls.__new__(cls)
    seq, rel = window_tensors(scenes.positions)  # [P, 2, 20]
    data.obs_traj, data.pred_traj = seq[:, :, :OBS_LEN], seq[:, :, OBS_LEN:]
    data.obs_traj_rel, data.pred_traj_rel = rel[:, :, :OBS_LEN], rel[:, :, OBS_LEN:]
    data.loss_mask = torch.ones(seq.shape[0], seq.shape[2])
    fits = [utils.poly_fit(s.double().numpy(), PRED_LEN, 0.002) for s in seq]
    data.non_linear_ped = torch.tensor(fits, dtype=torch.float)
    data.seq_start_end = list(zip(scenes.ptr[:-1].tolist(), scenes.ptr[1:].tolist(), strict=True))
    data.num_seq = len(scenes)
    for name, value in graphs(utils, data).items():
        setattr(data, name, value)
    return data


def stgcnn_graphs(utils: ModuleType, data) -> dict[str, list[Tensor]]:
    """Social-STGCNN's per-scene graphs: ``v_obs`` / ``A_obs`` / ``v_pred`` / ``A_pred``."""
    out: dict[str, list[Tensor]] = {"v_obs": [], "A_obs": [], "v_pred": [], "A_pred": []}
    for start, end in data.seq_start_end:
        for part, seq, rel in (
            ("obs", data.obs_traj, data.obs_traj_rel),
            ("pred", data.pred_traj, data.pred_traj_rel),
        ):
            v, a = utils.seq_to_graph(seq[start:end], rel[start:end], True)
            out[f"v_{part}"].append(v)
            out[f"A_{part}"].append(a)
    return out


def dstigcn_graphs(utils: ModuleType, data) -> dict[str, list[Tensor]]:
    """DSTIGCN's per-scene graphs: ``v_obs`` (with its time index) and ``v_pred``."""
    spans = [slice(s, e) for s, e in data.seq_start_end]
    return {
        "v_obs": [utils.seq_to_graph(data.obs_traj[i], data.obs_traj_rel[i], True) for i in spans],
        "v_pred": [
            utils.seq_to_graph(data.pred_traj[i], data.pred_traj_rel[i], False) for i in spans
        ],
    }


def feeder(utils: ModuleType, parts: dict[str, SceneSet], graphs: Callable) -> Callable:
    """A stand-in for ``TrajectoryDataset(data_dir, ...)``: the part named by ``data_dir``'s last
    folder (``.../train/``, ``.../val/``) from ``parts``."""
    cls = utils.TrajectoryDataset
    return lambda data_dir, **_: original_dataset(cls, utils, parts[Path(data_dir).name], graphs)


class _CpuTorch:
    """``torch`` as DSTIGCN's ``train.py`` sees it here: ``ones`` / ``eye`` ignore ``device``."""

    def __getattr__(self, name: str):
        attr = getattr(torch, name)
        if name in ("ones", "eye"):
            return lambda *args, device=None, **kwargs: attr(*args, **kwargs)
        return attr


@contextlib.contextmanager
def original_code(checkout: Path, argv: list[str]) -> Iterator[Path]:
    """Inside: the checkout first on ``sys.path``, ``sys.argv = argv``, the working directory a
    fresh folder (yielded; the original writes its checkpoints there), stdout into its
    ``train.log``, and the shims of the module docstring. Everything is undone after."""
    import networkx as nx

    with contextlib.ExitStack() as stack:
        work = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="oracle-")))
        patch = stack.enter_context(contextlib.ExitStack())
        for target, name, value in (
            (sys, "argv", argv),
            (sys, "path", [str(checkout), *sys.path]),
            (nx, "from_numpy_matrix", nx.from_numpy_array),
            (torch.Tensor, "cuda", lambda self, *a, **k: self),
            (nn.Module, "cuda", lambda self, *a, **k: self),
        ):
            patch.enter_context(_patched(target, name, value))
        stack.enter_context(contextlib.chdir(work))
        stack.enter_context(contextlib.redirect_stdout((work / "train.log").open("w")))
        try:
            yield work
        finally:
            for module in MODULES:
                sys.modules.pop(module, None)


@contextlib.contextmanager
def _patched(target: object, name: str, value: object) -> Iterator[None]:
    missing = object()
    saved = getattr(target, name, missing)
    setattr(target, name, value)
    try:
        yield
    finally:
        if saved is missing:
            delattr(target, name)
        else:
            setattr(target, name, saved)


def scene_by_scene(raw: Callable[[np.ndarray], Tensor]) -> Callable[[Tensor, Tensor], Gaussian2D]:
    """Our predictor interface over a one-scene network call ``raw(obs [n, 8, 2]) -> [n, 12, 5]``:
    ``(obs [B, N, 8, 2], mask [B, N]) -> displacement Gaussians [B, N, 12]``."""

    def predict(obs: Tensor, mask: Tensor) -> Gaussian2D:
        out = torch.zeros(*mask.shape, PRED_LEN, 5)
        for b, n in enumerate(mask.sum(1).tolist()):
            out[b, :n] = raw(obs[b, :n].numpy())
        return Gaussian2D.from_raw(out)

    return predict


def run_stgcnn(checkout: Path, parts: dict[str, SceneSet], dataset: str, seed: int) -> dict:
    """Social-STGCNN's ``train.py`` with ``train.sh``'s arguments, scored at ``val_best.pth``."""
    tag = f"social-stgcnn-{dataset}"
    argv = ["train.py", "--lr", "0.01", "--n_stgcnn", "1", "--n_txpcnn", "5", "--dataset"]
    argv += [dataset, "--tag", tag, "--use_lrschd", "--num_epochs", "250"]
    with original_code(checkout, argv) as work:
        utils = importlib.import_module("utils")
        utils.TrajectoryDataset = feeder(utils, parts, stgcnn_graphs)
        start = _seeded(seed)
        state = runpy.run_path(str(checkout / "train.py"), run_name="__main__")
        seconds = time.perf_counter() - start

        def raw(positions: np.ndarray) -> Tensor:
            v, a = utils.seq_to_graph(*window_tensors(positions), True)
            out, _ = state["model"](v[None].permute(0, 3, 1, 2), a)  # [1, 5, 12, n]
            return out[0].permute(2, 1, 0)

        best = work / "checkpoint" / tag / "val_best.pth"
        return _scored(state["model"], best, state["constant_metrics"], raw, parts, seed, seconds)


def run_dstigcn(checkout: Path, parts: dict[str, SceneSet], dataset: str, seed: int) -> dict:
    """DSTIGCN's ``train.main`` with its defaults, scored at its ``val_best.pth`` with the network
    its ``test-Lhs.py`` builds."""
    with original_code(checkout, ["train.py", "--dataset", dataset]) as work:
        train = importlib.import_module("train")
        train.TrajectoryDataset = feeder(sys.modules["utils"], parts, dstigcn_graphs)
        train.torch = _CpuTorch()
        start = _seeded(seed)
        train.main(train.args)
        seconds = time.perf_counter() - start
        model = sys.modules["model"].TrajectoryModel(
            number_asymmetric_conv_layer=7,
            embedding_dims=64,
            number_gcn_layers=1,
            dropout=0,
            obs_len=8,
            pred_len=12,
            n_tcn=5,
            out_dims=5,
        )
        utils = sys.modules["utils"]

        def raw(positions: np.ndarray) -> Tensor:
            v = utils.seq_to_graph(*window_tensors(positions), True)[None]  # [1, 8, n, 3]
            n = v.shape[2]
            identity = [torch.ones(OBS_LEN, n, n) * torch.eye(n)]
            identity += [torch.ones(n, OBS_LEN, OBS_LEN) * torch.eye(OBS_LEN)]
            return model(v, identity).permute(1, 0, 2)  # [12, n, 5] → [n, 12, 5]

        best = work / "checkpoints" / train.args.tag / dataset / "val_best.pth"
        return _scored(model, best, train.constant_metrics, raw, parts, seed, seconds)


def _seeded(seed: int) -> float:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    return time.perf_counter()


def _scored(model: nn.Module, best: Path, constant_metrics: dict, raw, parts, seed, seconds):
    """The row of a trained run: ``best`` (absent if no validation loss was ever finite: NaN)
    loaded into ``model`` and scored on the test part."""
    row = {"epoch": constant_metrics["min_val_epoch"], "train_s": round(seconds, 1)}
    keys = {"ade": "ade", "fde": "fde", "mean_abs_desv": "mean_abs_desv"}
    keys |= {f"desv{k}": f"desv_{k}" for k in (1, 2, 3)}
    if not best.is_file():
        return row | dict.fromkeys(keys, float("nan"))
    model.load_state_dict(torch.load(best))
    model.eval()
    metrics, _ = score(scene_by_scene(raw), parts["test"], seed=seed)
    return row | {ours: metrics[f"test/{key}"] for ours, key in keys.items()}


RUNS = {"social_stgcnn": (STGCNN, run_stgcnn), "dstigcn": (DSTIGCN, run_dstigcn)}


def seed_list(text: str) -> list[int]:
    """``"0-5"`` or ``"0,2,3"`` → seeds."""
    if "-" in text:
        lo, hi = text.split("-")
        return list(range(int(lo), int(hi) + 1))
    return [int(s) for s in text.split(",")]


def done_rows(path: Path) -> set[tuple[str, str, int]]:
    """(model, dataset, seed) of the rows already in ``path``."""
    if not path.is_file():
        return set()
    with path.open() as f:
        return {(r["model"], r["dataset"], int(r["seed"])) for r in csv.DictReader(f)}


def append_row(path: Path, row: dict) -> None:
    new = not path.is_file()
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, COLUMNS)
        if new:
            writer.writeheader()
        writer.writerow({k: f"{v:.6g}" if isinstance(v, float) else v for k, v in row.items()})


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--stgcnn", type=Path, help="checkout of Social-STGCNN at 333d3a5")
    parser.add_argument("--dstigcn", type=Path, help="checkout of DSTIGCN_Master at 32a6dd9")
    parser.add_argument("--datasets", default="eth,hotel", help="comma-separated datasets")
    parser.add_argument("--seeds", type=seed_list, default="0-5", help="'0-5' or '0,2,3'")
    parser.add_argument("--out", type=Path, default=Path("docs/tables/oracle_parity.csv"))
    args = parser.parse_args(argv)
    checkouts = {"social_stgcnn": args.stgcnn, "dstigcn": args.dstigcn}
    models = {
        name: RUNS[name][0].check(path, f"--{option}")
        for (name, path), option in zip(checkouts.items(), ("stgcnn", "dstigcn"), strict=True)
        if path is not None
    }
    if not models:
        parser.error("give --stgcnn <checkout> and/or --dstigcn <checkout>.")
    data = os.environ.get("CALIBRATION_DATA")
    if not data:
        raise SystemExit("CALIBRATION_DATA is not set; point it at the ETH/UCY folder.")
    done = done_rows(args.out)
    splits = functools.cache(lambda dataset: build_split(data, dataset))
    for name, checkout in models.items():
        for dataset in args.datasets.split(","):
            for seed in args.seeds:
                if (name, dataset, seed) in done:
                    continue
                row = RUNS[name][1](checkout, splits(dataset), dataset, seed)
                row = {"model": name, "dataset": dataset, "seed": seed, "source": "original"} | row
                append_row(args.out, row)
                print(", ".join(f"{k}={row[k]}" for k in COLUMNS), flush=True)


if __name__ == "__main__":
    main()
