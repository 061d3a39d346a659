"""Scene batches and the LightningDataModule that serves them."""

from __future__ import annotations

from dataclasses import dataclass

import lightning as L
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import DataLoader, Dataset, Sampler

from calibration import OBS_LEN
from calibration.data.splits import build_split
from calibration.data.windows import SceneSet


@dataclass
class SceneBatch:
    """B whole scenes padded to N pedestrian slots.

    obs [B, N, 8, 2] · fut [B, N, 12, 2] positions (metres) · mask [B, N] bool (real slots) ·
    ped_ids [B, N] (−1 in padding) · scene_index [B] (row in the split's SceneSet).
    """

    obs: Tensor
    fut: Tensor
    mask: Tensor
    ped_ids: Tensor
    scene_index: Tensor

    def targets(self, space: str) -> Tensor:
        """Targets ``[B, N, 12, 2]``: future positions, or per-step displacements."""
        if space == "position":
            return self.fut
        return torch.cat((self.obs[:, :, -1:], self.fut), dim=2).diff(dim=2)

    @property
    def step_mask(self) -> Tensor:
        """mask expanded over predicted steps: ``[B, N, 12]``."""
        return self.mask[..., None].expand(*self.mask.shape, self.fut.shape[2])


class SceneDataset(Dataset):
    """One item per scene window of a :class:`SceneSet`."""

    def __init__(self, scenes: SceneSet) -> None:
        self.scenes = scenes

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, s: int) -> tuple[int, np.ndarray, np.ndarray]:
        positions, ped_ids = self.scenes.scene(s)
        return s, positions, ped_ids


class SceneBatches(SceneDataset):
    """:class:`SceneDataset` indexed by whole batches (a list of scene indices, as
    :class:`SizeBucketSampler` yields them): one padded :class:`SceneBatch`, gathered in one
    indexing pass over the flat SceneSet instead of item by item."""

    def __getitem__(self, batch: list[int]) -> SceneBatch:
        index = np.asarray(batch, dtype=np.int64)
        lo = self.scenes.ptr[index]
        sizes = self.scenes.ptr[index + 1] - lo
        rows = np.repeat(lo - (np.cumsum(sizes) - sizes), sizes) + np.arange(sizes.sum())
        return padded(self.scenes.positions[rows], self.scenes.ped_ids[rows], sizes, index)


def already_collated(batch: SceneBatch) -> SceneBatch:
    """The DataLoader's ``collate_fn`` for :class:`SceneBatches` (a module-level function, so
    that worker processes can pickle it)."""
    return batch


def collate_scenes(items: list[tuple[int, np.ndarray, np.ndarray]]) -> SceneBatch:
    """Pad :class:`SceneDataset` items to the largest scene."""
    return padded(
        np.concatenate([p for _, p, _ in items]),
        np.concatenate([i for _, _, i in items]),
        np.array([len(p) for _, p, _ in items]),
        np.array([s for s, _, _ in items], dtype=np.int64),
    )


def padded(positions: np.ndarray, ped_ids: np.ndarray, sizes: np.ndarray, scene_index):
    """The :class:`SceneBatch` of B scenes of ``sizes [B]`` pedestrians whose rows
    ``positions [P, 20, 2]`` and ``ped_ids [P]`` lie scene after scene (P = Σ sizes)."""
    n_scenes, n_max = len(sizes), int(sizes.max())
    scene = np.repeat(np.arange(n_scenes), sizes)
    slot = np.arange(len(scene)) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    out = torch.zeros(n_scenes, n_max, *positions.shape[1:])
    out[scene, slot] = torch.from_numpy(np.ascontiguousarray(positions, dtype=np.float32))
    mask = torch.zeros(n_scenes, n_max, dtype=torch.bool)
    mask[scene, slot] = True
    ids = torch.full((n_scenes, n_max), -1, dtype=torch.long)
    ids[scene, slot] = torch.from_numpy(ped_ids.astype(np.int64))
    return SceneBatch(
        obs=out[:, :, :OBS_LEN],
        fut=out[:, :, OBS_LEN:],
        mask=mask,
        ped_ids=ids,
        scene_index=torch.from_numpy(np.asarray(scene_index, dtype=np.int64)),
    )


class SizeBucketSampler(Sampler[list[int]]):
    """Batches of scenes with similar pedestrian counts, so little compute goes to padding.

    Shuffling: a permutation seeded by (seed, epoch) — Lightning calls :meth:`set_epoch` on a
    DataLoader's ``sampler`` (so :func:`scene_loader` passes it as that, not as
    ``batch_sampler``, whose epoch Lightning never sets), and a resumed run sees the same
    batches — cut into pools of ``pool`` batches (``None``: one
    pool, the whole epoch), each pool sorted by scene size (ties in random order) and split
    into batches, the batches then shuffled. Larger pools pad less: what matters for models
    whose cost grows with N² per scene (DSTIGCN's interaction maps). Without shuffling: scenes
    sorted by size.
    """

    def __init__(
        self,
        sizes: np.ndarray,
        batch_size: int,
        shuffle: bool,
        seed: int = 0,
        pool: int | None = 20,
    ) -> None:
        if pool is not None and pool < 1:
            raise ValueError(
                f"model.train.<regime>.bucket_pool must be a number of batches ≥ 1 or null "
                f"(the whole epoch), got {pool}."
            )
        self.sizes = np.asarray(sizes)
        self.batch_size = batch_size
        self.shuffle = shuffle
        self.seed = seed
        self.pool = pool
        self.epoch = 0

    def __len__(self) -> int:
        return -(-len(self.sizes) // self.batch_size)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __iter__(self):
        if not self.shuffle:
            order = np.argsort(self.sizes, kind="stable")
            yield from (
                order[i : i + self.batch_size].tolist()
                for i in range(0, len(order), self.batch_size)
            )
            return
        rng = np.random.default_rng((self.seed, self.epoch))
        perm = rng.permutation(len(self.sizes))
        step = len(perm) if self.pool is None else self.batch_size * self.pool
        batches = []
        for i in range(0, len(perm), step):
            chunk = perm[i : i + step]
            chunk = chunk[np.argsort(self.sizes[chunk], kind="stable")]
            batches += [
                chunk[j : j + self.batch_size].tolist()
                for j in range(0, len(chunk), self.batch_size)
            ]
        yield from (batches[k] for k in rng.permutation(len(batches)))


class UniformSampler(SizeBucketSampler):
    """Batches of scenes as the original loops draw them (``train.loop=original``): a uniform
    permutation seeded by (seed, epoch), cut into consecutive batches, the last one short (or,
    with ``drop_last``, never drawn); without shuffling, the scenes in their order (the split's
    file and time order)."""

    def __init__(self, *args, drop_last: bool = False, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.drop_last = drop_last

    def __len__(self) -> int:
        return len(self.sizes) // self.batch_size if self.drop_last else super().__len__()

    def __iter__(self):
        n = len(self.sizes)
        order = np.random.default_rng((self.seed, self.epoch)).permutation(n)
        order = order if self.shuffle else np.arange(n)
        size = self.batch_size
        yield from (order[i * size : (i + 1) * size].tolist() for i in range(len(self)))


def scene_loader(
    scenes: SceneSet,
    batch_size: int,
    shuffle: bool,
    seed: int = 0,
    num_workers: int = 0,
    pool: int | None = 20,
    uniform: bool = False,
    drop_last: bool = False,
) -> DataLoader:
    """Batches of whole scenes, bucketed by size (see :class:`SizeBucketSampler`) or, with
    ``uniform``, in a uniform order (:class:`UniformSampler`, without the short batch under
    ``drop_last``), reshuffled every epoch."""
    sizes = np.diff(scenes.ptr)
    if uniform:
        sampler = UniformSampler(sizes, batch_size, shuffle, seed, pool, drop_last=drop_last)
    else:
        sampler = SizeBucketSampler(sizes, batch_size, shuffle, seed, pool)
    return DataLoader(  # batch_size=None: the sampler's items are whole batches
        SceneBatches(scenes),
        sampler=sampler,
        batch_size=None,
        collate_fn=already_collated,
        num_workers=num_workers,
    )


class TrajectoryDataModule(L.LightningDataModule):
    """Train / val / test scene windows of one dataset under one split (see ``build_split``;
    under ``validation=none`` the val part is empty)."""

    def __init__(
        self,
        data_dir: str,
        dataset: str,
        split: str = "in_distribution",
        cut: float = 0.7,
        val_share: float = 0.1,
        min_peds: int = 2,
        use_extras: bool = False,
        unit: str = "frames",
        validation: str = "best",
        batch_size: int = 16,
        eval_batch_size: int = 64,
        num_workers: int = 0,
        seed: int = 0,
        bucket_pool: int | None = 20,
        uniform: bool = False,
        drop_last: bool = False,
    ) -> None:
        super().__init__()
        self.options = dict(
            data_dir=data_dir,
            dataset=dataset,
            split=split,
            cut=cut,
            val_share=val_share,
            min_peds=min_peds,
            use_extras=use_extras,
            unit=unit,
            validation=validation,
        )
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size
        self.num_workers = num_workers
        self.seed = seed
        self.bucket_pool = bucket_pool
        self.uniform = uniform  # training batches in a uniform order (train.loop=original)
        self.drop_last = drop_last  # uniform: the short training batch never drawn
        self.parts: dict[str, SceneSet] = {}

    def setup(self, stage: str | None = None) -> None:
        if not self.parts:
            self.parts = build_split(**self.options)
            validation = self.options["validation"]
            for part, scenes in self.parts.items():
                if len(scenes) == 0 and (part, validation) != ("val", "none"):
                    raise ValueError(
                        f"the {part} part of {self.options['dataset']} "
                        f"({self.options['split']}) holds no window with "
                        f"≥ {self.options['min_peds']} pedestrians; lower windows.min_peds or "
                        "change the split options."
                    )

    def _loader(self, part: str, shuffle: bool) -> DataLoader:
        self.setup()
        size = self.batch_size if shuffle else self.eval_batch_size
        drop_last = self.drop_last and shuffle
        if drop_last and len(self.parts[part]) < size:
            raise ValueError(
                f"the {part} part holds {len(self.parts[part])} windows, not one full batch of "
                f"{size}, and the original loop (train.loop=original) drops the short batch; "
                "lower model.train.<regime>.batch_size."
            )
        return scene_loader(
            self.parts[part],
            size,
            shuffle,
            self.seed,
            self.num_workers,
            self.bucket_pool,
            uniform=self.uniform,
            drop_last=drop_last,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)
