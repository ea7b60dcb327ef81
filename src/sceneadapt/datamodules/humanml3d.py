"""HumanML3D text-motion data as a LightningDataModule (docs/facts.md §1.5, §3.1).

Reads the release layout (``new_joint_vecs/``, ``texts/``, ``train/val/test.txt``, ``Mean.npy``,
``Std.npy``) through a cached index (:mod:`.hml_index`) and yields the shared batch of
:mod:`.batch`. Per sample, as MDM's ``Text2MotionDatasetV2``: pick one caption at random, crop a
random window whose length is rounded down to a multiple of ``unit_length`` (4), one unit shorter
with probability 1/3 (the coin over {single, single, double}). The dataset yields that raw window;
the collate (:class:`FeatureTransform`, one vectorised call per batch) optionally converts it to the
global root form (:func:`~sceneadapt.motion.to_abs_root`, so each window starts at the origin,
angle 0, like a clip of its own), normalises, and zero-pads in normalised space to ``max_motion_length``.

Statistics: the released ``Mean.npy``/``Std.npy`` describe relative-root features only; with
``abs_root=True`` the statistics are computed from the training split's kept clips in abs form by
the reference group-averaging (:meth:`Normalizer.from_features`) and cached beside the index.
Validation and test crops and captions are seeded per sample, so every epoch sees the same ones.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, get_worker_info

from sceneadapt.datamodules.batch import MotionCollate, MotionSample
from sceneadapt.datamodules.bucketing import LengthBucketBatchSampler
from sceneadapt.datamodules.hml_index import HmlIndex, IndexConfig, open_index
from sceneadapt.errors import InputError
from sceneadapt.io import atomic_write, cache_dir_for, inside_root
from sceneadapt.motion import FEATURE_DIM, Normalizer, to_abs_root
from sceneadapt.text import CachedTextEncoder, TextEncoder, build_text_encoder

log = logging.getLogger(__name__)


def default_cache_dir(root: str | os.PathLike) -> Path:
    """``$SCENEADAPT_CACHE`` (default ``~/.cache/sceneadapt``) / ``humanml3d-<hash of root>``
    (:func:`sceneadapt.io.cache_dir_for`)."""
    return cache_dir_for("humanml3d", root)


class FeatureTransform:
    """``(B, T, 263)`` raw relative features -> model input: abs-root form if asked, then normalised.

    Causal along T (``to_abs_root`` integrates past frames only), so zero padding after a clip
    never changes its valid frames.
    """

    def __init__(self, normalizer: Normalizer, abs_root: bool):
        self.normalizer, self.abs_root = normalizer, abs_root
        self._mean = torch.from_numpy(normalizer.mean)
        self._std = torch.from_numpy(normalizer.std)

    def __call__(self, motion: torch.Tensor) -> torch.Tensor:
        """Works in place on a float32 CPU ``motion`` (the collate's buffer) and returns it."""
        if self.abs_root:
            motion.copy_(to_abs_root(motion))
        # Normalizer.normalize's (x - mean) / std, in place: a 64 x 196 x 263 batch is 13 MB and
        # fresh temporaries of that size cost more than the arithmetic.
        return motion.sub_(self._mean).div_(self._std)


class HumanML3DDataset(Dataset):
    """Samples of one split -> :class:`MotionSample` with ``motion`` the *raw* relative-root
    window ``(L, 263)``, L <= max_frames; ``self.transform`` (:class:`FeatureTransform`) turns a
    padded batch of them into model input, as the DataModule's collate does.

    ``text_table`` ``(U, D)`` holds the embedding of each distinct caption; ``caption_rows`` ``(K,)``
    maps the index's captions to its rows. ``random_crop=False`` seeds each sample's crop and
    caption choice by ``(seed, i)``.
    """

    def __init__(
        self,
        index: HmlIndex,
        normalizer: Normalizer,
        text_table: torch.Tensor,
        caption_rows: np.ndarray,
        *,
        abs_root: bool,
        max_frames: int = 196,
        unit_length: int = 4,
        random_crop: bool = True,
        seed: int = 0,
    ):
        self.index = index
        self.normalizer = normalizer
        self.text_table = text_table
        self.caption_rows = caption_rows
        self.abs_root = abs_root
        self.transform = FeatureTransform(normalizer, abs_root)
        self.max_frames = int(max_frames)
        self.unit = int(unit_length)
        self.random_crop = random_crop
        self.seed = int(seed)
        self._rng, self._rng_key = None, None
        # Sample i's first feature row (clip offset + segment start), precomputed for speed.
        self._row0 = index.clip_offsets[index.clip] + index.start
        self._len = index.end - index.start
        # MDM crop: each sample's window is its length rounded down to a unit, at most max_frames
        self._crop = np.minimum(self._len, self.max_frames) // self.unit * self.unit

    def __len__(self) -> int:
        return len(self.index)

    def crop_lengths(self) -> np.ndarray:
        """``(N,)`` the longest window each sample can yield (its crops are at most this long)."""
        return self._crop.copy()

    def _generator(self, i: int) -> np.random.Generator:
        if not self.random_crop:
            return np.random.default_rng((self.seed, i))
        # One stream per DataLoader worker (and per epoch unless workers persist), seeded by torch;
        # in the main process, by torch's seed at the first draw.
        info = get_worker_info()
        key = "main" if info is None else info.seed
        if key != self._rng_key:
            self._rng = np.random.default_rng(torch.initial_seed() if info is None else info.seed)
            self._rng_key = key
        return self._rng

    def reseed(self, seed: int) -> None:
        """Start a new random-crop stream in the main process; :class:`~sceneadapt.training.resume.
        ResumableLoader` calls it at each pass so that a resumed run replays the same crops."""
        self._rng, self._rng_key = np.random.default_rng(seed), "main"

    def __getitem__(self, i: int) -> MotionSample:
        rng = self._generator(i)
        idx = self.index
        lo, hi = int(idx.caption_offsets[i]), int(idx.caption_offsets[i + 1])
        k = lo + int(rng.integers(hi - lo)) if hi - lo > 1 else lo
        length = int(self._len[i])
        # MDM crop (self._crop); "double" (1 in 3) drops one more unit.
        m = int(self._crop[i])
        if rng.integers(3) == 2 and m > self.unit:
            m -= self.unit
        row = int(self._row0[i]) + int(rng.integers(length - m + 1))
        return {
            "motion": torch.from_numpy(np.array(idx.features[row : row + m])),
            "text": str(idx.captions[k]),
            "text_emb": self.text_table[int(self.caption_rows[k])],
            "tokens": str(idx.tokens[k]),
            "name": str(idx.names[i]),
        }


def _abs_root_frames(index: HmlIndex, group: int = 256):
    """The index's whole clips in abs-root form, ``group`` clips per ``(sum T, 263)`` array.

    One batched :func:`to_abs_root` per group (it restarts at each clip's frame 0); the
    statistics do not depend on how frames are grouped, and this is ~100x fewer Python calls.
    """
    lengths = index.clip_lengths
    for g in range(0, len(lengths), group):
        rows = range(g, min(g + group, len(lengths)))
        buf = np.zeros((len(rows), int(lengths[g : g + group].max()), FEATURE_DIM), np.float32)
        for j, c in enumerate(rows):
            buf[j, : lengths[c]] = index.clip_features(c)
        converted = to_abs_root(buf)
        yield np.concatenate([converted[j, : lengths[c]] for j, c in enumerate(rows)])


class HumanML3DDataModule(L.LightningDataModule):
    """HumanML3D (or any directory in its layout) for text-to-motion training.

    Args (plain types, for LightningCLI / YAML recipes):
        root: the HumanML3D folder.
        abs_root: train on the global-root form (the paper, CondMDI "abs_3d") with statistics
            computed from the training split; ``False`` uses the released relative features and
            ``Mean.npy``/``Std.npy``.
        text_encoder: ``"minilm"`` (offline default), ``"hash"``, ``"clip:<folder>"``... see
            :func:`~sceneadapt.text.build_text_encoder`.
        max_motion_length: padded length T (196); min_motion_length / max_source_length: the
            ``40 <= len < 200`` filter; unit_length: crop granularity (4).
        bucket_pool: train on length-bucketed batches padded to their longest clip (sorted in
            pools of this many batches, :mod:`~sceneadapt.datamodules.bucketing`); 0 pads every
            batch to ``max_motion_length`` as MDM does.
        cache_dir: where the index, abs statistics and text embeddings are cached (default
            :func:`default_cache_dir`); cache_text: keep caption embeddings there.

    After :meth:`setup`: ``normalizer`` (store ``normalizer.to_dict()`` in checkpoints),
    ``text_encoder``, ``text_dim``, ``skipped`` (per split: counts of clips/segments filtered out).
    """

    feature_dim = FEATURE_DIM

    def __init__(
        self,
        root: str,
        batch_size: int = 64,
        num_workers: int = 0,
        abs_root: bool = True,
        text_encoder: str = "minilm",
        max_motion_length: int = 196,
        min_motion_length: int = 40,
        max_source_length: int = 200,
        unit_length: int = 4,
        train_split: str = "train",
        val_split: str = "val",
        test_split: str = "test",
        motion_dir: str = "new_joint_vecs",
        text_dir: str = "texts",
        cache_dir: str | None = None,
        cache_text: bool = True,
        text_device: str = "cpu",
        seed: int = 0,
        drop_last: bool = True,
        pin_memory: bool = False,
        persistent_workers: bool = False,
        bucket_pool: int = 0,
    ):
        # Explicit arguments: under LightningCLI a bare save_hyperparameters() records the arguments of
        # the DataModule the CLI instantiated, which is the outer one when this is built inside
        # SceneAdaptDataModule.
        args = {k: v for k, v in locals().items() if k not in ("self", "__class__")}
        super().__init__()
        self.save_hyperparameters(args)
        if max_motion_length < unit_length or max_motion_length % unit_length:
            raise InputError("max_motion_length", f"must be a positive multiple of unit_length={unit_length}")
        if not 0 < min_motion_length < max_source_length:
            raise InputError("min_motion_length", "need 0 < min_motion_length < max_source_length")
        if bucket_pool < 0:
            raise InputError("bucket_pool", f"must be >= 0 (0 = no bucketing), got {bucket_pool}")
        self.root = Path(root).resolve()
        if not self.root.is_dir():
            raise InputError(root, "HumanML3D folder not found")
        self.batch_size, self.num_workers, self.abs_root = batch_size, num_workers, abs_root
        self.max_motion_length, self.unit_length, self.seed = max_motion_length, unit_length, seed
        self.cache_dir = Path(cache_dir).expanduser() if cache_dir else default_cache_dir(self.root)
        self.index_config = IndexConfig(motion_dir, text_dir, min_motion_length, max_source_length)
        self.splits = {"train": train_split, "val": val_split, "test": test_split}
        self.skipped: dict[str, dict[str, int]] = {}
        self._indices: dict[str, HmlIndex] = {}
        self._datasets: dict[str, HumanML3DDataset] = {}
        self._normalizer: Normalizer | None = None
        self._text_encoder: TextEncoder | None = None

    # -- shared state -----------------------------------------------------------------------------
    def index(self, split: str) -> HmlIndex:
        """The (cached) index of ``train``/``val``/``test``."""
        if split not in self._indices:
            idx = open_index(self.root, self.splits[split], self.index_config, self.cache_dir)
            self._indices[split] = idx
            self.skipped[split] = idx.skipped
            if idx.skipped:
                log.info("HumanML3D %s: %d samples; skipped %s", split, len(idx), idx.skipped)
        return self._indices[split]

    @property
    def text_encoder(self) -> TextEncoder:
        """The caption encoder (built on first use)."""
        if self._text_encoder is None:
            self._text_encoder = build_text_encoder(self.hparams.text_encoder, device=self.hparams.text_device)
        return self._text_encoder

    @property
    def text_dim(self) -> int:
        return self.text_encoder.dim

    @property
    def normalizer(self) -> Normalizer:
        """Relative form: ``Mean.npy``/``Std.npy``; abs form: training-split statistics (cached)."""
        if self._normalizer is None:
            self._normalizer = self._abs_stats() if self.abs_root else self._released_stats()
        return self._normalizer

    def use_normalizer(self, normalizer: Normalizer) -> None:
        """Normalise with given statistics (a checkpoint's, when fine-tuning it) instead of the folder's;
        datasets already built are rebuilt on next use (the cached index is kept)."""
        self._normalizer = normalizer
        self._datasets.clear()

    def _released_stats(self) -> Normalizer:
        return Normalizer.from_files(inside_root(self.root, "Mean.npy"), inside_root(self.root, "Std.npy"))

    def _abs_stats(self) -> Normalizer:
        train = self.index("train")
        path = self.cache_dir / f"abs-stats-{train.key[:20]}.npz"
        if path.is_file():
            try:
                with np.load(path, allow_pickle=False) as z:
                    if str(z["key"]) == train.key:
                        return Normalizer(z["mean"], z["std"])
            except (OSError, ValueError, KeyError, InputError) as e:
                log.warning("%s: unreadable statistics cache (%s); recomputing", path, e)
        try:
            norm = Normalizer.from_features(_abs_root_frames(train))
        except InputError as e:
            raise InputError(self.root / f"{self.splits['train']}.txt", f"abs-root statistics: {e.fault}") from None
        with atomic_write(path) as f:
            np.savez(f, key=np.array(train.key), mean=norm.mean, std=norm.std)
        log.info("HumanML3D: abs-root statistics from %d training clips -> %s", len(train.clip_names), path)
        return norm

    def _text_table(self, index: HmlIndex) -> tuple[torch.Tensor, np.ndarray]:
        """``(U, D)`` embeddings of the split's distinct captions and the ``(K,)`` caption -> row map."""
        unique, rows = np.unique(index.captions, return_inverse=True)
        encoder = self.text_encoder
        if self.hparams.cache_text:
            encoder = CachedTextEncoder(encoder, self.cache_dir / "text")
        return encoder.encode([str(u) for u in unique]), rows.astype(np.int64)

    def dataset(self, split: str) -> HumanML3DDataset:
        if split not in self._datasets:
            normalizer = self.normalizer  # first: bad Mean/Std fail before any index is built
            index = self.index(split)
            table, rows = self._text_table(index)
            self._datasets[split] = HumanML3DDataset(
                index, normalizer, table, rows, abs_root=self.abs_root,
                max_frames=self.max_motion_length, unit_length=self.unit_length,
                random_crop=split == "train", seed=self.seed,
            )  # fmt: skip
        return self._datasets[split]

    # -- Lightning hooks ---------------------------------------------------------------------------
    def prepare_data(self) -> None:
        """Build the caches (index, statistics, caption embeddings) once, on rank 0."""
        for split in ("train", "val"):
            self.dataset(split)

    def setup(self, stage: str | None = None) -> None:
        wanted = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("test",)}
        for split in wanted.get(stage, ("train", "val", "test")):
            self.dataset(split)

    def _loader(self, split: str, train: bool) -> DataLoader:
        workers, dataset = self.num_workers, self.dataset(split)
        common = dict(
            num_workers=workers,
            pin_memory=self.hparams.pin_memory,
            persistent_workers=self.hparams.persistent_workers and workers > 0,
        )
        if train and self.hparams.bucket_pool > 0:
            lengths = dataset.crop_lengths()
            sampler = LengthBucketBatchSampler(lengths, self.batch_size, self.hparams.drop_last, self.hparams.bucket_pool)
            # a sorted batch is all short or all long clips: weigh its loss by its frames, as a random
            # batch's frames are weighed (each batch stands for batch_size clips of the mean length)
            loss_frames = self.batch_size * float(lengths.mean())
            collate = MotionCollate(self.max_motion_length, dataset.transform, pad_multiple=self.unit_length,
                                    loss_frames=loss_frames)
            return DataLoader(dataset, batch_sampler=sampler, collate_fn=collate, **common)
        return DataLoader(
            dataset,
            batch_size=self.batch_size,
            shuffle=train,
            drop_last=train and self.hparams.drop_last,
            collate_fn=MotionCollate(self.max_motion_length, dataset.transform),
            **common,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", train=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", train=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", train=False)

    def predict_dataloader(self) -> DataLoader:
        return self._loader("test", train=False)

    def state_dict(self) -> dict[str, Any]:
        """Saved in Lightning checkpoints: the statistics the model was trained with."""
        stats = {k: torch.from_numpy(v) for k, v in self.normalizer.to_dict().items()}
        return {"abs_root": self.abs_root, "normalizer": stats, "text_encoder": self.hparams.text_encoder}
