"""Scene batches and the LightningDataModule that serves them."""

from __future__ import annotations

from dataclasses import dataclass

import lightning as L
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import DataLoader, Dataset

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
        self.parts: dict[str, SceneSet] = {}

    def setup(self, stage: str | None = None) -> None:
        if not self.parts:
            self.parts = build_split(**self.options)
            for part, scenes in self.parts.items():
                if len(scenes) == 0:
                    raise ValueError(
                        f"the {part} part of {self.options['dataset']} "
                        f"({self.options['split']}) holds no window with "
                        f"≥ {self.options['min_peds']} pedestrians; lower data.min_peds or "
                        "change the split options."
                    )

    def _loader(self, part: str, shuffle: bool) -> DataLoader:
        self.setup()
        generator = torch.Generator().manual_seed(self.seed) if shuffle else None
        return DataLoader(
            SceneDataset(self.parts[part]),
            batch_size=self.batch_size if shuffle else self.eval_batch_size,
            shuffle=shuffle,
            generator=generator,
            collate_fn=collate_scenes,
            num_workers=self.num_workers,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)
