"""``SceneAdaptDataModule``: the Stage 2 mix of scene–motion and text–motion batches (paper §"Stage 2").

``root`` holds ``humanml3d/`` (HumanML3D layout) and ``trumans/`` (TRUMANS layout), as
``sceneadapt synth`` writes them. Every training step yields one dict::

    {"scene": <TrumansDataModule batch>,     # scene–motion clips: local grid, has_scene True, text ""
     "prior": <HumanML3DDataModule batch>}   # text–motion clips: captions, has_scene False

built with Lightning's ``CombinedLoader`` in ``"max_size_cycle"`` mode: an epoch lasts as long as the
longer loader, and the shorter one restarts (reshuffled) when it runs out, so every step has both.
Validation uses ``"min_size"`` (both loaders advance together, nothing repeats). Batch sizes are
separate (``scene_batch_size``, ``prior_batch_size``). The 10% text dropout on prior batches and the
10% null scene on scene batches are Stage 2's (``SceneAware``), not the data's.

One normalisation for both: the abs-root statistics of the HumanML3D training split (what Stage 0 was
trained with, ``HumanML3DDataModule(abs_root=True).normalizer``) normalise the TRUMANS clips too.
Scene batches carry zero text embeddings of the prior's encoder width, or with ``captions="actions"`` the
template captions of the actions placed in each clip, encoded by the prior's encoder (text–scene–motion
triplets, :mod:`~sceneadapt.datamodules.triplets`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import lightning.pytorch as pl
from lightning.pytorch.utilities import CombinedLoader

from sceneadapt.datamodules.humanml3d import HumanML3DDataModule
from sceneadapt.datamodules.trumans import TrumansDataModule
from sceneadapt.datamodules.trumans_split import SplitBy
from sceneadapt.errors import InputError
from sceneadapt.motion import Normalizer


class SceneAdaptDataModule(pl.LightningDataModule):
    """Args (plain types, for LightningCLI recipes):
        root: folder holding ``humanml3d/`` and ``trumans/`` (names configurable).
        scene_batch_size, prior_batch_size: batch sizes of the two streams.
        text_encoder: caption encoder of the prior batches (must be the Stage 0 model's).
        clip_frames, clip_stride, source_fps, target_fps, grid_extent, scene_outside, val_fraction, test_fraction,
            joints_file: passed to :class:`TrumansDataModule`. ``clip_stride`` (default ``clip_frames``) is the
            scene clips' window stride; below ``clip_frames`` the windows overlap (more training clips).
        split_by: ``"auto" | "sequence" | "room"``, which rule splits the scene clips
            (:mod:`~sceneadapt.datamodules.trumans_split`; ``auto``: by room from 10 rooms on), the
            evaluation set's too.
        mirror_prob: probability of serving a training scene clip mirrored, motion and local grid together
            (:mod:`~sceneadapt.datamodules.augment`; 0 = off; val and test never).
        max_frames: padded length T of both streams (196).
        prior_bucket_pool: length-bucketed prior batches (``HumanML3DDataModule(bucket_pool=...)``;
            the prior loss is its own forward pass, so its T need not be the scene clips').
        cache_dir: cache folder for both (default: each dataset's own).
        captions: ``"none"`` (the paper's scene–motion pairs) or ``"actions"`` (triplet captions on the scene
            clips, :class:`TrumansDataModule`'s).
    """

    def __init__(
        self,
        root: str,
        scene_batch_size: int = 32,
        prior_batch_size: int = 32,
        num_workers: int = 0,
        text_encoder: str = "minilm",
        humanml3d_dir: str = "humanml3d",
        trumans_dir: str = "trumans",
        max_frames: int = 196,
        clip_frames: int = 196,
        clip_stride: int | None = None,
        source_fps: int = 30,
        target_fps: int = 15,
        grid_extent: list[float] | None = None,
        scene_outside: str = "solid",
        joints_file: str = "human_joints.npy",
        val_fraction: float = 0.05,
        test_fraction: float = 0.05,
        cache_dir: str | None = None,
        seed: int = 0,
        prior_bucket_pool: int = 0,
        split_by: SplitBy = "auto",
        mirror_prob: float = 0.0,
        captions: str = "none",
    ):
        super().__init__()
        self.save_hyperparameters()
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(root, "world folder not found (it should hold humanml3d/ and trumans/)")
        for sub in (humanml3d_dir, trumans_dir):
            if not (self.root / sub).is_dir():
                raise InputError(self.root / sub, "folder not found")
        sub_cache = (lambda name: str(Path(cache_dir) / name)) if cache_dir else (lambda name: None)
        self.prior = HumanML3DDataModule(
            str(self.root / humanml3d_dir), batch_size=prior_batch_size, num_workers=num_workers, abs_root=True,
            text_encoder=text_encoder, max_motion_length=max_frames, cache_dir=sub_cache("humanml3d"), seed=seed,
            bucket_pool=prior_bucket_pool,
        )
        self._scene_kwargs: dict[str, Any] = dict(
            batch_size=scene_batch_size, num_workers=num_workers, joints_file=joints_file, source_fps=source_fps,
            target_fps=target_fps, clip_frames=clip_frames, clip_stride=clip_stride, max_frames=max_frames,
            grid_extent=grid_extent, scene_outside=scene_outside, val_fraction=val_fraction, test_fraction=test_fraction,
            cache_dir=sub_cache("trumans"), split_by=split_by, mirror_prob=mirror_prob, captions=captions,
        )
        self._trumans_root = str(self.root / trumans_dir)
        self._scene: TrumansDataModule | None = None

    @property
    def grid_spec(self):
        """The local grid the scene batches carry (:class:`~sceneadapt.scene.LocalGridSpec`)."""
        return self.scene.grid_spec

    @property
    def normalizer(self) -> Normalizer:
        """The shared statistics: abs-root, HumanML3D training split."""
        return self.prior.normalizer

    @property
    def scene(self) -> TrumansDataModule:
        """The TRUMANS stream, normalised with :attr:`normalizer` (built on first use)."""
        if self._scene is None:
            self._scene = TrumansDataModule(
                self._trumans_root, normalizer=self.normalizer.to_dict(), text_dim=self.prior.text_dim, **self._scene_kwargs
            )
            if self._scene.captions != "none":
                self._scene.use_text_encoder(self.prior.text_encoder)
        return self._scene

    def prepare_data(self) -> None:
        self.prior.prepare_data()
        self.scene.prepare_data()

    def setup(self, stage: str | None = None) -> None:
        self.prior.setup(stage)
        self.scene.setup(stage)

    def train_dataloader(self) -> CombinedLoader:
        return CombinedLoader({"scene": self.scene.train_dataloader(), "prior": self.prior.train_dataloader()}, mode="max_size_cycle")

    def val_dataloader(self) -> CombinedLoader:
        return CombinedLoader({"scene": self.scene.val_dataloader(), "prior": self.prior.val_dataloader()}, mode="min_size")

    def test_dataloader(self) -> CombinedLoader:
        return CombinedLoader({"scene": self.scene.test_dataloader(), "prior": self.prior.test_dataloader()}, mode="min_size")

    # -- scene handles for metrics (world frame) ---------------------------------------------------
    def sdf(self, scene_name: str):
        return self.scene.sdf(scene_name)

    def sdfs(self, scene_names: Sequence[str]) -> list:
        return self.scene.sdfs(scene_names)

    def state_dict(self) -> dict[str, Any]:
        return self.prior.state_dict()
