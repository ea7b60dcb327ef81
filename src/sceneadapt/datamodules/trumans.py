"""``TrumansDataModule``: scene–motion clips from the TRUMANS release layout (paper §"Training Dataset").

Each sequence is cut into 196-frame clips in the canonical frame with their local scene grids
(:mod:`~sceneadapt.datamodules.trumans_clips`: 30 → 15 fps, the windows, the canonical frame, the global root,
the grid; its steps 1–5).

Preprocessed clips (raw features, grids, start poses) are cached in one ``.npz`` (no pickle, written
atomically) keyed by the preprocessing settings and the source files' sizes and mtimes; a second
``setup`` only loads it. Normalisation is applied on the fly, so one cache serves any statistics.

Normalisation must be the one the Stage 0 model was trained with so that scene batches and text
batches share it: ``normalizer`` is a :meth:`Normalizer.to_dict` dict, a folder with ``Mean.npy`` /
``Std.npy`` (e.g. a saved Stage 0 run), a ``.npz`` with ``mean`` and ``std``, or a HumanML3D release
folder (then the abs-root statistics of its training split, from ``HumanML3DDataModule``). ``None``
computes statistics from this dataset's training clips (standalone use only).

Splits: ``split_by`` ``"sequence" | "room" | "auto"`` with ``val_fraction`` / ``test_fraction``, the rule
the evaluation set shares (:mod:`~sceneadapt.datamodules.trumans_split`). ``mirror_prob``: training clips
served mirrored, motion and grid (:mod:`~sceneadapt.datamodules.augment`). ``clip_stride`` < ``clip_frames``:
overlapping windows (all splits).

``captions="actions"``: each clip carries a template caption of the actions placed in its window and its
embedding (text–scene–motion triplets for the Table 1 baselines; :mod:`~sceneadapt.datamodules.triplets`);
the default ``"none"`` gives TRUMANS's empty text and zero embeddings.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import warnings
from pathlib import Path
from typing import Any, Sequence

import lightning.pytorch as pl
import numpy as np
import torch
from torch.utils.data import DataLoader

from sceneadapt.datamodules.augment import MirroredClips, check_mirror_prob, load_or_build_mirrors, room_sdf
from sceneadapt.datamodules.batch import SCENE_SHAPE
from sceneadapt.datamodules.trumans_clips import TrumansClips, TrumansCollate, preprocess_release
from sceneadapt.datamodules.trumans_clips import clip_offsets as clip_offsets  # re-exported: its old home
from sceneadapt.datamodules.trumans_release import TrumansRelease
from sceneadapt.datamodules.trumans_split import AUGMENT_SUFFIX as AUGMENT_SUFFIX  # re-exported: its old home
from sceneadapt.datamodules.trumans_split import SPLITS, SplitBy, SplitRule, check_split_by, split_rule
from sceneadapt.datamodules.trumans_split import hash_split as hash_split
from sceneadapt.datamodules.triplets import clip_captions
from sceneadapt.errors import InputError
from sceneadapt.io import atomic_write, cache_dir_for
from sceneadapt.motion import Normalizer
from sceneadapt.scene import LocalGridSpec

log = logging.getLogger(__name__)

CACHE_VERSION = 2  # 2: canonical frame (scale, floor) per clip, grid spec with its occupancy rule


def resolve_normalizer(spec: str | os.PathLike | dict | Normalizer | None) -> Normalizer | None:
    """A :class:`Normalizer` from the forms the module docstring lists (``None`` stays ``None``)."""
    if spec is None or isinstance(spec, Normalizer):
        return spec
    if isinstance(spec, dict):
        return Normalizer.from_dict(spec)
    path = Path(spec)
    if path.is_file() and path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                return Normalizer.from_dict({k: z[k] for k in z.files})
        except (ValueError, OSError) as e:
            raise InputError(path, f"not a readable stats archive ({e})") from None
    if path.is_dir() and (path / "new_joint_vecs").is_dir():
        from sceneadapt.datamodules.humanml3d import HumanML3DDataModule

        return HumanML3DDataModule(str(path), abs_root=True).normalizer
    if path.is_dir():
        return Normalizer.from_files(path / "Mean.npy", path / "Std.npy")
    raise InputError(path, "normalizer must be a stats folder (Mean.npy/Std.npy), a .npz with mean/std, or a HumanML3D folder")


class TrumansDataModule(pl.LightningDataModule):
    """Scene–motion batches from a TRUMANS-layout folder (see the module docstring).

    Batches follow :mod:`sceneadapt.datamodules.batch` with ``scene`` (B, 1, *grid_shape) and
    ``has_scene`` True, ``text`` "" with zero ``text_emb`` (B, text_dim), plus ``start_xz`` (B, 2),
    ``start_heading`` (B,) and ``scene_name``. :meth:`sdf` gives each scene's SDF grid for metrics.

    ``preprocess_split``: preprocess (and cache) only the sequences of this split, e.g. for an evaluation
    of the test split (the clips are those of a full preprocessing; the other splits are then empty).
    ``split_by``: ``"auto" | "sequence" | "room"`` (:mod:`~sceneadapt.datamodules.trumans_split`).
    ``mirror_prob``: probability in [0, 1] of serving a training clip mirrored (module docstring).
    ``captions``: ``"none"`` or ``"actions"`` (triplet captions; module docstring), encoded with
    ``text_encoder`` (a :func:`~sceneadapt.text.build_text_encoder` name) or the encoder given to
    :meth:`use_text_encoder`.
    """

    def __init__(
        self,
        root: str,
        normalizer: str | dict | None = None,
        batch_size: int = 32,
        num_workers: int = 0,
        joints_file: str = "human_joints.npy",
        source_fps: int = 30,
        target_fps: int = 15,
        clip_frames: int = 196,
        clip_stride: int | None = None,
        max_frames: int = 196,
        grid_extent: list[float] | None = None,  # [xlo, xhi, ylo, yhi, zlo, zhi]; None = scene.DEFAULT_EXTENT
        scene_outside: str = "solid",  # SDF beyond the Scene/ grids' x/z faces: "solid" (TRUMANS) | "free"
        text_dim: int = 384,
        val_fraction: float = 0.05,
        test_fraction: float = 0.05,
        cache_dir: str | None = None,
        shuffle: bool = True,
        drop_last: bool = False,
        progress: bool = False,
        preprocess_split: str | None = None,
        split_by: SplitBy = "auto",
        mirror_prob: float = 0.0,
        captions: str = "none",
        text_encoder: str = "minilm",
    ):
        _init_args = {k: v for k, v in locals().items() if k not in ("self", "__class__")}
        super().__init__()
        # explicit arguments (see HumanML3DDataModule: this one is built inside SceneAdaptDataModule)
        self.save_hyperparameters({k: v for k, v in _init_args.items() if k != "normalizer"})
        if source_fps % target_fps:
            raise ValueError(f"source_fps ({source_fps}) must be a multiple of target_fps ({target_fps})")
        if clip_frames > max_frames:
            raise ValueError(f"clip_frames ({clip_frames}) exceeds max_frames ({max_frames})")
        self.root, self.joints_file = Path(root), joints_file
        self.normalizer_spec = normalizer
        self.batch_size, self.num_workers = int(batch_size), int(num_workers)
        self.step = source_fps // target_fps
        self.clip_frames, self.clip_stride = int(clip_frames), int(clip_stride or clip_frames)
        self.max_frames, self.grid_shape = int(max_frames), tuple(SCENE_SHAPE[1:])  # the batch contract's 24³
        self.grid_extent = None if grid_extent is None else [float(e) for e in grid_extent]
        self.grid_spec = LocalGridSpec.from_flat_extent(self.grid_extent, shape=self.grid_shape)
        self.scene_outside = scene_outside
        self.text_dim, self.val_fraction, self.test_fraction = int(text_dim), float(val_fraction), float(test_fraction)
        self.cache_dir = Path(cache_dir) if cache_dir else cache_dir_for("trumans", self.root)  # never in the dataset
        self.shuffle, self.drop_last, self.progress = shuffle, drop_last, progress
        if preprocess_split is not None and preprocess_split not in SPLITS:
            raise InputError("preprocess_split", f"must be one of {', '.join(SPLITS)} or None, got {preprocess_split!r}")
        self.preprocess_split, self.split_by = preprocess_split, check_split_by(split_by)
        self.mirror_prob, self.mirrors, self._mirror_sdfs = check_mirror_prob(mirror_prob), None, {}
        if captions not in ("none", "actions"):
            raise InputError("captions", f"must be 'none' or 'actions', got {captions!r}")
        self.captions, self.text_encoder_name, self._text_encoder = captions, text_encoder, None
        self._captions: tuple[list[str], torch.Tensor] | None = None
        self._rule: SplitRule | None = None
        self.release: TrumansRelease | None = None
        self.arrays: dict[str, np.ndarray] | None = None
        self.stats: dict[str, int] = {}
        self.normalizer: Normalizer | None = None
        self.splits: dict[str, np.ndarray] = {}
        self.loaded_from_cache = False

    # -- preprocessing and cache ----------------------------------------------------------------
    def _settings(self) -> dict[str, Any]:
        out = {"version": CACHE_VERSION, "joints_file": self.joints_file, "step": self.step,
               "clip_frames": self.clip_frames, "clip_stride": self.clip_stride,
               "grid": self.grid_spec.to_dict(), "scene_outside": self.scene_outside}
        if self.preprocess_split is not None:  # only then: the full preprocessing keeps its cache key
            out["preprocess_split"] = self.preprocess_split
            if self.split_rule().by == "room":  # a sequence rule keeps the key it had before rooms
                out["split"] = self.split_rule().describe()
        return out

    def cache_path(self) -> Path:
        """The cache file for these settings and the current source files."""
        files = [self.joints_file, "seg_name.npy", "frame_id.npy", "scene_list.npy", "scene_flag.npy", "bad_frames.npy"]
        files += sorted(f"Scene/{p.name}" for p in (self.root / "Scene").glob("*.npy"))
        finger = []
        for f in files:
            p = self.root / f
            st = p.stat() if p.exists() else None
            finger.append([f, st.st_size if st else -1, st.st_mtime_ns if st else -1])
        key = json.dumps({"settings": self._settings(), "root": str(self.root.resolve()), "files": finger}, sort_keys=True)
        return self.cache_dir / f"trumans_clips_{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"

    def _load_cache(self, path: Path) -> bool:
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError):
            return False
        need = {"features", "grid", "start_xz", "start_heading", "start_scale", "start_floor", "scene_index", "seg_name",
                "frame_id", "stats"}
        if not need <= set(arrays):
            return False
        self.stats = json.loads(str(arrays.pop("stats")))
        self.arrays = arrays
        return True

    def _write_cache(self, path: Path) -> None:
        try:
            with atomic_write(path) as f:
                np.savez(f, stats=np.array(json.dumps(self.stats)), **self.arrays)
        except (InputError, OSError) as e:
            warnings.warn(f"TRUMANS clip cache not written ({e}); the next setup preprocesses again", stacklevel=2)

    def prepare_data(self) -> None:
        """Preprocess once (rank 0) and write the cache; :meth:`setup` then only loads it."""
        self._load_or_build()

    def _open_release(self) -> None:
        if self.release is None:
            self.release = TrumansRelease.open(self.root, self.joints_file, cache_dir=self.cache_dir, outside=self.scene_outside)

    def _load_or_build(self) -> None:
        if self.arrays is not None:
            return
        self._open_release()
        path = self.cache_path()
        if path.is_file() and self._load_cache(path):
            self.loaded_from_cache = True
            return
        keep = None
        if self.preprocess_split is not None:
            rule, wanted = self.split_rule(), self.preprocess_split
            keep = lambda name, room: rule.in_split(name, room, wanted)  # noqa: E731
        self.arrays, self.stats = preprocess_release(
            self.release, step=self.step, clip_frames=self.clip_frames, clip_stride=self.clip_stride,
            grid=self.grid_spec, progress=self.progress, keep=keep,
        )
        log.info("TRUMANS %s: %d clips from %d sequences; skipped %d sequences shorter than a clip and %d clips "
                 "touching bad frames", self.root, self.stats["clips"], self.stats["sequences"],
                 self.stats["short_sequences"], self.stats["bad_clips"])
        if self.stats["nonfinite_clips"]:
            warnings.warn(f"{self.root / self.joints_file}: {self.stats['nonfinite_clips']} clips skipped: their joints hold "
                          "NaN/inf on frames bad_frames.npy does not mark", stacklevel=2)
        self._write_cache(path)

    # -- splits, normalisation, loaders -----------------------------------------------------------
    def split_rule(self) -> SplitRule:
        """The resolved ``split_by`` rule for this release (read once)."""
        if self._rule is None:
            self._open_release()
            self._rule = split_rule(self.root, self.release.scene_list, self.split_by, self.val_fraction, self.test_fraction)
        return self._rule

    def _assign_splits(self) -> None:
        rule, rooms = self.split_rule(), self.release.scene_list
        clips = list(zip((str(n) for n in self.arrays["seg_name"]), (rooms[int(i)] for i in self.arrays["scene_index"])))
        self.splits = {s: np.flatnonzero([rule.in_split(n, r, s) for n, r in clips]) for s in SPLITS}

    def setup(self, stage: str | None = None) -> None:
        self._load_or_build()
        if not self.splits:
            self._assign_splits()
        if self.normalizer is None:
            self.normalizer = resolve_normalizer(self.normalizer_spec)
        if self.normalizer is None:
            train = self.splits["train"]
            if train.size == 0:
                raise InputError(self.root, "no training clips to compute normalisation statistics from")
            self.normalizer = Normalizer.from_features(self.arrays["features"][k] for k in train)
        if self.captions == "actions" and self._captions is None:
            self._captions = self.clip_captions()
        if self.mirror_prob > 0 and self.mirrors is None:
            self.mirrors = load_or_build_mirrors(self.release, self.arrays, self.splits["train"], self.cache_path(), step=self.step,
                                                 clip_frames=self.clip_frames, grid=self.grid_spec)

    def use_text_encoder(self, encoder: Any) -> None:
        """Encode the triplet captions with ``encoder`` (a :class:`~sceneadapt.text.TextEncoder`: the prior
        stream's, so both streams share one)."""
        self._text_encoder = encoder

    def clip_captions(self) -> tuple[list[str], torch.Tensor]:
        """Every clip's triplet caption and its ``(M, text_dim)`` embedding (module docstring)."""
        from sceneadapt.text import CachedTextEncoder, build_text_encoder

        self._load_or_build()
        texts = clip_captions(self.root, self.arrays["seg_name"], self.arrays["frame_id"], self.clip_frames * self.step)
        encoder = self._text_encoder or build_text_encoder(self.text_encoder_name)
        if encoder.dim != self.text_dim:
            raise InputError("text_encoder", f"{encoder.name} gives {encoder.dim}-d embeddings, the batches carry {self.text_dim}")
        unique = sorted(set(texts))
        table = CachedTextEncoder(encoder, self.cache_dir / "text").encode(unique) if unique else torch.zeros(0, self.text_dim)
        row = {t: i for i, t in enumerate(unique)}
        return texts, table[[row[t] for t in texts]] if texts else torch.zeros(0, self.text_dim)

    def dataset(self, split: str) -> TrumansClips:
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        self.setup()
        clips = TrumansClips(self.arrays, self.splits[split], self.release.scene_list, self.normalizer, self.text_dim,
                             self._captions)
        if split == "train" and self.mirror_prob > 0:  # val and test are never mirrored
            return MirroredClips(clips, self.mirrors, self.mirror_prob)
        return clips

    def _loader(self, split: str, shuffle: bool, drop_last: bool = False) -> DataLoader:
        ds = self.dataset(split)
        if len(ds) == 0:
            if split == "train":
                raise InputError(self.root, f"the train split has no clips ({self.stats})")
            # an empty val/test loader: Lightning skips the loop (small worlds may hash no sequence there)
            warnings.warn(f"{self.root}: the {split} split has no clips; its loader is empty", stacklevel=2)
        return DataLoader(ds, batch_size=self.batch_size, shuffle=shuffle, num_workers=self.num_workers,
                          collate_fn=TrumansCollate(self.max_frames), drop_last=drop_last and len(ds) > self.batch_size,
                          persistent_workers=self.num_workers > 0)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", self.shuffle, self.drop_last)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", False)

    def state_dict(self) -> dict[str, Any]:
        """Saved in Lightning checkpoints: the statistics the batches were normalised with."""
        if self.normalizer is None:
            return {}
        return {"normalizer": {k: torch.from_numpy(v) for k, v in self.normalizer.to_dict().items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "normalizer" in state:
            self.normalizer = Normalizer.from_dict(state["normalizer"])

    # -- scene handles for metrics --------------------------------------------------------------
    def occupancy(self, scene_name: str):
        """The scene's full :class:`~sceneadapt.scene.OccupancyGrid` (world frame)."""
        self._load_or_build()
        return self.release.occupancy(scene_name)

    def sdf(self, scene_name: str):
        """The scene's :class:`~sceneadapt.scene.SDFGrid` (world frame), built once and kept; a mirrored
        training sample's ``scene_name`` gives the x-mirrored room (:func:`~sceneadapt.datamodules.augment.room_sdf`)."""
        self._load_or_build()
        return room_sdf(self.release, scene_name, self._mirror_sdfs)

    def sdfs(self, scene_names: Sequence[str]) -> list:
        """One SDF grid per batch entry (``batch["scene_name"]``), for ``metric.update(joints, sdfs)``."""
        return [self.sdf(n) for n in scene_names]
