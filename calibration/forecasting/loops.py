"""The training loop as a reading (``train.loop``): ours, or the original code bases'.

``ours`` (the default) pools the (pedestrian, step) terms of a batch of scenes, batches scenes
of similar sizes, pools validation alike, bounds σ and ρ (:meth:`Gaussian2D.from_raw`) and
fails a diverged run. ``original`` reads the loops of Social-STGCNN (abduallahmohamed/
Social-STGCNN at 333d3a5) and DSTIGCN (Chenwangxing/DSTIGCN_Master at 32a6dd9), each line with
its source in docs/paper_choices.md (*The original training loops*):

- each scene's mean NLL over its pedestrian-steps (:func:`~calibration.losses.nll.scene_nll`),
  summed over a group of 128 scenes (``batch_size × accumulate``) and divided by 128; the
  last scene of every group and the epoch's last scene are never added (:func:`kept`);
- scenes shuffled uniformly each epoch, cut in consecutive batches (no size buckets);
- validation: the mean over scenes of their mean loss, under the same skips, in file order
  (so the last window is dropped);
- σ = exp and ρ = tanh unclamped, the NLL floored at density 1e-20;
- divergence flags the run (tag ``diverged``) instead of failing it: training goes on and the
  best finite checkpoint by ``val/loss`` is kept;
- DSTIGCN: its original's integer sampling offsets and dropout at validation and test
  (:data:`ORIGINAL_NET`); Adam 0.01, weight decay 1e-4 and clipping at 10 are its
  ``model.train.nll`` settings under either loop.
"""

from __future__ import annotations

import torch
from torch import Tensor

LOOPS = ("ours", "original")
#: The architectures ``original`` reads, with the network options their original loop implies.
ORIGINAL_NET: dict[str, dict] = {
    "social_stgcnn": {},
    "dstigcn": {"integer_offsets": True, "always_dropout": True},
}


def check_loop(name: str) -> str:
    if name not in LOOPS:
        raise ValueError(f"unknown train.loop {name!r}; choose one of {list(LOOPS)}.")
    return name


def loop_errors(loop: str, arch: str, loss: str) -> list[str]:
    """One line per reason the loop cannot train ``arch`` with ``loss``."""
    if loop not in LOOPS:
        return [f"train.loop={loop} must be one of {' | '.join(LOOPS)}."]
    if loop == "ours":
        return []
    errors = []
    if arch not in ORIGINAL_NET:
        errors.append(
            f"train.loop=original reads the loops of {' and '.join(ORIGINAL_NET)} only, not "
            f"model={arch}; use train.loop=ours."
        )
    if loss != "nll":
        errors.append(f"train.loop=original trains the NLL (the originals' loss), not loss={loss}.")
    return errors


def kept(position: Tensor, group: int, last: int) -> Tensor:
    """Which scenes at ``position [B]`` (0-based, in the loop's order) the original adds: not
    the last of each ``group`` (its step divides what came before) nor the one at ``last``
    (the epoch's, or the part's, last scene) → bool ``[B]``."""
    return ((position + 1) % group != 0) & (position != last)


def epoch_positions(
    batch_idx: int, batch_size: int, n: int, last_batch: bool
) -> tuple[Tensor, int]:
    """Positions in the epoch of a training batch's ``n`` scenes (consecutive batches of
    ``batch_size``), and the epoch's last position (−1 unless this is the last batch)."""
    start = batch_idx * batch_size
    return torch.arange(start, start + n), start + n - 1 if last_batch else -1


def original_loss(per_scene: Tensor, keep: Tensor, per_forward: int) -> Tensor:
    """The loss of one forward of ``per_forward`` scenes: the kept scenes' mean NLLs
    ``per_scene [B]`` summed and divided by ``per_forward``. Lightning divides it by the
    accumulation, so an optimiser step's loss is the sum over its 128 scenes / 128, the
    original's (a group short of 128, the epoch's last, is still divided by 128)."""
    return torch.where(keep, per_scene, 0.0).sum() / per_forward
