"""In-memory batches in the project's batch format, for stage tests that must not depend on a dataset."""

from __future__ import annotations

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset

from sceneadapt.motion import Normalizer


class FakeClips(Dataset):
    def __init__(self, n: int, T: int, text_dim: int, scene: bool, seed: int = 0):
        g = torch.Generator().manual_seed(seed)
        self.motion = torch.randn(n, T, 263, generator=g) * 0.5
        self.lengths = torch.randint(T // 2, T + 1, (n,), generator=g)
        self.text_emb = torch.randn(n, text_dim, generator=g)
        self.scene = (torch.rand(n, 1, 24, 24, 24, generator=g) > 0.9).float() if scene else None
        self.T = T

    def __len__(self) -> int:
        return self.motion.shape[0]

    def __getitem__(self, i: int) -> dict:
        L_ = int(self.lengths[i])
        pad = torch.arange(self.T) >= L_
        item = {"motion": self.motion[i].masked_fill(pad[:, None], 0.0), "pad_mask": pad, "lengths": torch.tensor(L_),
                "text_emb": self.text_emb[i]}
        if self.scene is not None:
            item.update(scene=self.scene[i], has_scene=torch.tensor(True), text_emb=torch.zeros_like(self.text_emb[i]))
        return item


class FakeDataModule(L.LightningDataModule):
    """Text–motion batches; ``mixed=True`` yields Stage 2's ``{"scene": ..., "prior": ...}``."""

    def __init__(self, n: int = 16, T: int = 24, text_dim: int = 16, batch_size: int = 4, mixed: bool = False):
        super().__init__()
        self.n, self.T, self.text_dim, self.batch_size, self.mixed = n, T, text_dim, batch_size, mixed
        self.normalizer = Normalizer(torch.zeros(263).numpy(), torch.ones(263).numpy())
        self.abs_root = True

    def _loader(self, scene: bool, seed: int) -> DataLoader:
        return DataLoader(FakeClips(self.n, self.T, self.text_dim, scene, seed), batch_size=self.batch_size)

    def train_dataloader(self):
        if self.mixed:
            from lightning.pytorch.utilities import CombinedLoader

            return CombinedLoader({"scene": self._loader(True, 1), "prior": self._loader(False, 2)}, "max_size_cycle")
        return self._loader(False, 0)

    def val_dataloader(self):
        return self._loader(self.mixed, 3)
