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


def collate_scenes(items: list[tuple[int, np.ndarray, np.ndarray]]) -> SceneBatch:
    """Pad scenes to the largest one in the batch."""
    n_max = max(len(p) for _, p, _ in items)
    seq_len = items[0][1].shape[1]
    positions = torch.zeros(len(items), n_max, seq_len, 2)
    mask = torch.zeros(len(items), n_max, dtype=torch.bool)
    ped_ids = torch.full((len(items), n_max), -1, dtype=torch.long)
    for b, (_, pos, ids) in enumerate(items):
        positions[b, : len(pos)] = torch.from_numpy(pos)
        mask[b, : len(pos)] = True
        ped_ids[b, : len(pos)] = torch.from_numpy(ids)
    return SceneBatch(
        obs=positions[:, :, :OBS_LEN],
        fut=positions[:, :, OBS_LEN:],
        mask=mask,
        ped_ids=ped_ids,
        scene_index=torch.tensor([s for s, _, _ in items]),
    )


class SizeBucketSampler(Sampler[list[int]]):
    """Batches of scenes with similar pedestrian counts, so little compute goes to padding.

    Shuffling: a permutation seeded by (seed, epoch) — Lightning calls :meth:`set_epoch`, so a
    resumed run sees the same batches — cut into pools of ``pool`` batches (``None``: one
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


def scene_loader(
    scenes: SceneSet,
    batch_size: int,
    shuffle: bool,
    seed: int = 0,
    num_workers: int = 0,
    pool: int | None = 20,
) -> DataLoader:
    """Batches of whole scenes, bucketed by size (see :class:`SizeBucketSampler`)."""
    sampler = SizeBucketSampler(np.diff(scenes.ptr), batch_size, shuffle, seed, pool)
    return DataLoader(
        SceneDataset(scenes),
        batch_sampler=sampler,
        collate_fn=collate_scenes,
        num_workers=num_workers,
    )


class TrajectoryDataModule(L.LightningDataModule):
    """Train / val / test scene windows of one dataset under one split (see ``build_split``)."""

    def __init__(
        self,
        data_dir: str,
        dataset: str,
        split: str = "in_distribution",
        cut: float = 0.7,
        val_share: float = 0.1,
        min_peds: int = 2,
        use_extras: bool = False,
        batch_size: int = 16,
        eval_batch_size: int = 64,
        num_workers: int = 0,
        seed: int = 0,
        bucket_pool: int | None = 20,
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
        )
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size
        self.num_workers = num_workers
        self.seed = seed
        self.bucket_pool = bucket_pool
        self.parts: dict[str, SceneSet] = {}

    def setup(self, stage: str | None = None) -> None:
        if not self.parts:
            self.parts = build_split(**self.options)
            for part, scenes in self.parts.items():
                if len(scenes) == 0:
                    raise ValueError(
                        f"the {part} part of {self.options['dataset']} "
                        f"({self.options['split']}) holds no window with "
                        f"≥ {self.options['min_peds']} pedestrians; lower windows.min_peds or "
                        "change the split options."
                    )

    def _loader(self, part: str, shuffle: bool) -> DataLoader:
        self.setup()
        size = self.batch_size if shuffle else self.eval_batch_size
        return scene_loader(
            self.parts[part], size, shuffle, self.seed, self.num_workers, self.bucket_pool
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)
