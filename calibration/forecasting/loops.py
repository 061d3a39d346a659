"""The training loop as a reading (``train.loop``): ours, or the original code bases'.

``ours`` (the default) pools the (pedestrian, step) terms of a batch of scenes, batches scenes
of similar sizes, pools validation alike, bounds σ and ρ (:meth:`Gaussian2D.from_raw`), keeps
the best epoch by ``val/loss`` and fails a diverged run. ``original`` reads the loops of
Social-STGCNN (abduallahmohamed/Social-STGCNN at 333d3a5), DSTIGCN (Chenwangxing/DSTIGCN_Master
at 32a6dd9) and the two LSTMs (Golchoubian/PolarCollisionGrid-UncertaintyAware at a800966),
each line with its source in docs/paper_choices.md (*The original training loops*):

- each scene's mean NLL over its pedestrian-steps (:func:`~calibration.losses.nll.scene_nll`),
  summed over the scenes of an optimiser step and divided by their number
  (:func:`original_loss`): 128 scenes (``batch_size × accumulate``) for the GCNs, whose
  accumulation never adds the last scene of every group nor the epoch's last (:func:`kept`);
  10 for the LSTMs, which add every scene, their observed transitions included
  (``score_observed``), and never draw the epoch's short batch (``drop_last``);
- scenes shuffled uniformly each epoch, cut in consecutive batches (no size buckets);
- validation: the mean over scenes of their mean loss, under the same skips, in file order
  (so the GCNs' last window is dropped), selects the epoch kept; the LSTMs' epoch is picked
  after training by the mean over scenes of each scene's ADE (``val/scene_ade``);
- σ = exp and ρ = tanh unclamped, the NLL floored at density 1e-20;
- divergence flags the run (tag ``diverged``) instead of failing it: training goes on and the
  best finite checkpoint is kept;
- DSTIGCN: its original's integer sampling offsets and dropout at validation and test
  (:data:`ORIGINAL`); Adam 0.01, weight decay 1e-4 and clipping at 10 are its
  ``model.train.nll`` settings under either loop, as RMSprop 1e-3 without clipping or decay
  are the LSTMs'.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

LOOPS = ("ours", "original")


@dataclass(frozen=True)
class OriginalLoop:
    """What one original loop does where ours differs (``train.loop=original``).

    ``net``: the network options it implies; ``skips``: its step branch never adds the last
    scene of each group nor the epoch's last (:func:`kept`); ``drop_last``: the epoch's short
    training batch is never drawn; ``monitor``: the validation metric its epoch is chosen by
    (None: the config's ``monitor``, ``val/loss``).
    """

    net: dict = field(default_factory=dict)
    skips: bool = True
    drop_last: bool = False
    monitor: str | None = None

    def added(self, position: Tensor, group: int, last: int) -> Tensor:
        """Which scenes at ``position [B]`` the loss adds (:func:`kept`, or all) → bool ``[B]``."""
        if self.skips:
            return kept(position, group, last)
        return torch.ones_like(position, dtype=torch.bool)


_LSTM = OriginalLoop({"score_observed": True}, skips=False, drop_last=True, monitor="val/scene_ade")
#: The architectures ``original`` reads, with their loops.
ORIGINAL: dict[str, OriginalLoop] = {
    "social_stgcnn": OriginalLoop(),
    "dstigcn": OriginalLoop({"integer_offsets": True, "always_dropout": True}),
    "vlstm": _LSTM,
    "slstm": _LSTM,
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
    if arch not in ORIGINAL:
        errors.append(
            f"train.loop=original reads the loops of {' | '.join(ORIGINAL)} only, not "
            f"model={arch}; use train.loop=ours."
        )
    if loss != "nll":
        errors.append(f"train.loop=original trains the NLL (the originals' loss), not loss={loss}.")
    return errors


def original_loop(arch: str) -> OriginalLoop:
    """The original loop of ``arch``, or a one-line error."""
    if arch not in ORIGINAL:
        raise ValueError(loop_errors("original", arch, "nll")[0])
    return ORIGINAL[arch]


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


def scene_ade(mean: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Each scene's mean displacement error over its valid (pedestrian, step) entries:
    ``mean``, ``target [B, N, T, 2]`` positions, ``mask [B, N, T]`` → ``[B]``."""
    error = (mean - target).norm(dim=-1).where(mask, 0.0)
    return error.sum((1, 2)) / mask.sum((1, 2))


def original_loss(per_scene: Tensor, keep: Tensor, per_forward: int) -> Tensor:
    """The loss of one forward of ``per_forward`` scenes: the kept scenes' mean NLLs
    ``per_scene [B]`` summed and divided by ``per_forward``. Lightning divides it by the
    accumulation, so an optimiser step's loss is the sum over its scenes / their number (the
    GCNs' 128: a group short of 128, the epoch's last, is still divided by 128; the LSTMs'
    10, each step a full batch)."""
    return torch.where(keep, per_scene, 0.0).sum() / per_forward
