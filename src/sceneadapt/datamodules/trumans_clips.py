"""TRUMANS sequences into clips (paper §"Training Dataset"): the arrays a
:class:`~sceneadapt.datamodules.trumans.TrumansDataModule` caches (:func:`preprocess_release`), and its clips
as a Dataset (:class:`TrumansClips`) with their collate (:class:`TrumansCollate`).

Per sequence (a contiguous run of one ``seg_name``, see :mod:`~sceneadapt.datamodules.trumans_release`):

1. **30 → 15 fps** by keeping every ``source_fps // target_fps``-th frame (the paper downsamples by 2;
   TRUMANS's slow motion then matches HumanML3D's 20 fps speed).
2. **196-frame clips**, ``clip_stride`` frames apart. A clip of L feature frames takes L + 1 resampled
   frames, because :func:`~sceneadapt.motion.features_from_joints` returns T − 1 features for T joints
   (docs/facts.md §1.1). Sequences shorter than one clip are skipped and counted
   (``stats["short_sequences"]``); a clip whose 30 fps span touches a bad frame is skipped
   (``stats["bad_clips"]``), and so is one whose joints hold NaN/inf on frames the release does not mark
   bad (``stats["nonfinite_clips"]``, with a warning naming the count).
3. **Canonical frame.** The features put the frame-0 pelvis at the origin facing +Z, retargeted to the
   T2M skeleton, which scales the whole trajectory by the leg-length ratio and moves the clip's lowest
   point to y = 0, as HumanML3D's pipeline does (docs/facts.md §1.3). The clip records that transform
   (:class:`~sceneadapt.motion.CanonicalFrame`): ``start_xz`` = world frame-0 pelvis (x, z),
   ``start_heading`` (radians about +Y from +Z to the frame-0 forward direction), ``start_scale`` and
   ``start_floor``, so ``world = R_y(heading) · (canonical + (0, floor, 0)) / scale + (x, 0, z)``
   (:func:`sceneadapt.scene.to_world`). **The scene goes through the same transform** (step 5): a body
   of any proportions meets in its canonical frame the obstacles it met in the capture
   (docs/scene.md, "Registration"). ``scale = 1, floor = 0`` for T2M-sized bodies on the floor.
4. **Global root** (:func:`~sceneadapt.motion.to_abs_root`), the form the paper trains on.
5. **Local scene grid**: :meth:`~sceneadapt.scene.LocalGridSpec.grid` in the clip's canonical frame
   (step 3): 24³ cells over ``grid_extent`` (default :data:`sceneadapt.scene.DEFAULT_EXTENT`), occupied
   where a joint would collide, looked up in the scene's SDF grid (built from ``Scene/<name>.npy``, out of
   bounds solid; ``Scene_mesh/`` is not needed). The same SDF grid is the metrics' handle
   (:meth:`~sceneadapt.datamodules.trumans.TrumansDataModule.sdf`). A sequence whose pelvis leaves its
   ``Scene/`` grid is refused (:class:`~sceneadapt.errors.InputError` naming the frames): its scene cannot be
   what it moved in.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from sceneadapt.datamodules.batch import MotionCollate, collate_motion
from sceneadapt.datamodules.trumans_release import TrumansRelease, check_inside_scene
from sceneadapt.motion import Normalizer, canonical_frame, features_from_joints, to_abs_root
from sceneadapt.motion.skeleton import FEET_THRESHOLD
from sceneadapt.scene import LocalGridSpec


def clip_offsets(num_frames: int, clip_frames: int, clip_stride: int) -> list[int]:
    """Start indices (in resampled frames) of the clips of a sequence of ``num_frames`` resampled frames;
    each clip uses ``clip_frames + 1`` frames (T − 1 feature convention)."""
    return list(range(0, num_frames - clip_frames, clip_stride)) if num_frames > clip_frames else []


def preprocess_release(
    release: TrumansRelease,
    *,
    step: int = 2,
    clip_frames: int = 196,
    clip_stride: int = 196,
    grid: LocalGridSpec | None = None,
    feet_threshold: float = FEET_THRESHOLD,
    progress: bool = False,
    keep: Callable[[str, str], bool] | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """Steps 1–5 of the module docstring over every sequence of ``release`` (those that
    ``keep(seg_name, room)`` accepts, when given).

    Returns arrays for M clips — ``features`` (M, L, 263) float32 raw abs-root features, ``grid``
    (M, *grid.shape) bool, ``start_xz`` (M, 2), ``start_heading`` (M,), ``start_scale`` (M,),
    ``start_floor`` (M,), ``scene_index`` (M,), ``seg_name`` (M,) str, ``frame_id`` (M,) (first frame)
    — and counts (``sequences``, ``short_sequences``, ``bad_clips``, ``clips``).
    """
    grid = LocalGridSpec() if grid is None else grid
    keys = ("features", "start_xz", "start_heading", "start_scale", "start_floor", "scene_index", "seg_name", "frame_id")
    out: dict[str, list] = {k: [] for k in keys}
    stats = {"sequences": 0, "short_sequences": 0, "bad_clips": 0, "nonfinite_clips": 0, "clips": 0}
    seqs = release.sequences()
    if progress:
        from tqdm.auto import tqdm

        seqs = tqdm(seqs, desc="TRUMANS clips", unit="seq")
    for seq in seqs:
        if keep is not None and not keep(str(seq.seg_name), release.scene_list[seq.scene_index]):
            continue
        stats["sequences"] += 1
        check_inside_scene(release, seq)
        frames = np.arange(seq.start, seq.stop, step)  # 30 -> 15 fps (step 1)
        offsets = clip_offsets(len(frames), clip_frames, clip_stride)
        if not offsets:
            stats["short_sequences"] += 1
            continue
        for off in offsets:
            raw = frames[off : off + clip_frames + 1]
            if release.bad[raw[0] : raw[-1] + 1].any():
                stats["bad_clips"] += 1
                continue
            joints = release.body_joints(int(raw[0]), int(raw[-1]) + 1, step)
            if not np.isfinite(joints).all():  # a tracking gap the release did not mark bad: skipped and counted
                stats["nonfinite_clips"] += 1
                continue
            name = f"{seq.seg_name}@{int(release.frame_id[raw[0]])}"
            feats = to_abs_root(features_from_joints(joints, feet_threshold, where=f"{release.root.name}:{name}"))
            out["features"].append(feats.astype(np.float32))
            frame = canonical_frame(joints)  # the transform the features applied (step 3)
            out["start_xz"].append(np.asarray(frame.origin_xz, np.float64))
            out["start_heading"].append(frame.heading)
            out["start_scale"].append(frame.scale)
            out["start_floor"].append(frame.floor)
            out["scene_index"].append(seq.scene_index)
            out["seg_name"].append(seq.seg_name)
            out["frame_id"].append(int(release.frame_id[raw[0]]))
            stats["clips"] += 1
    # step 5, batched per scene (one SDF lookup pass per chunk of clips)
    grids = np.zeros((stats["clips"], *grid.shape), dtype=bool)
    scene_index = np.asarray(out["scene_index"], np.int64)
    origins, headings = np.asarray(out["start_xz"]).reshape(-1, 2), np.asarray(out["start_heading"])
    scales, floors = np.asarray(out["start_scale"], np.float64), np.asarray(out["start_floor"], np.float64)
    for s in np.unique(scene_index):
        sdf = release.sdf(release.scene_list[int(s)])
        sel = np.flatnonzero(scene_index == s)
        for chunk in np.array_split(sel, max(1, int(np.ceil(len(sel) / 64)))):
            grids[chunk] = grid.grid(sdf, origins[chunk], headings[chunk], scales[chunk], floors[chunk]).cpu().numpy() > 0.5
    arrays = {
        "features": np.stack(out["features"]) if out["features"] else np.zeros((0, clip_frames, 263), np.float32),
        "grid": grids,
        "start_xz": origins.astype(np.float32),
        "start_heading": headings.astype(np.float32),
        "start_scale": scales.astype(np.float32),
        "start_floor": floors.astype(np.float32),
        "scene_index": scene_index,
        "seg_name": np.asarray(out["seg_name"], dtype=str),
        "frame_id": np.asarray(out["frame_id"], np.int64),
    }
    return arrays, stats


class TrumansClips(Dataset):
    """Clips of one split as :class:`~sceneadapt.datamodules.batch.MotionSample` dicts plus ``start_xz``
    (2,), ``start_heading`` () and ``scene_name``; ``motion`` (L, 263) normalised, ``scene`` (1, *grid)."""

    def __init__(self, arrays: dict[str, np.ndarray], index: np.ndarray, scene_list: list[str], normalizer: Normalizer, text_dim: int,
                 captions: tuple[list[str], torch.Tensor] | None = None):
        self.arrays, self.index, self.scene_list = arrays, np.asarray(index, np.int64), scene_list
        self.normalizer, self.text_dim = normalizer, int(text_dim)
        self.captions = captions  # (one caption per clip, (M, text_dim) embeddings) or None: TRUMANS's empty text

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, Any]:
        k = int(self.index[i])
        a = self.arrays
        return {
            "motion": torch.from_numpy(self.normalizer.normalize(a["features"][k])),
            "text": self.captions[0][k] if self.captions else "",
            "text_emb": self.captions[1][k] if self.captions else torch.zeros(self.text_dim),
            "tokens": "",
            "name": f"{a['seg_name'][k]}@{int(a['frame_id'][k])}",
            "scene": torch.from_numpy(a["grid"][k].astype(np.float32))[None],
            "start_xz": torch.from_numpy(a["start_xz"][k]),
            "start_heading": torch.tensor(float(a["start_heading"][k])),
            "start_scale": torch.tensor(float(a["start_scale"][k])),
            "start_floor": torch.tensor(float(a["start_floor"][k])),
            "scene_name": self.scene_list[int(a["scene_index"][k])],
        }


class TrumansCollate(MotionCollate):
    """:func:`collate_motion` plus ``start_xz`` (B, 2), ``start_heading``, ``start_scale``, ``start_floor``
    (B,) and ``scene_name`` list[str]."""

    def __call__(self, samples: Sequence[dict[str, Any]]) -> dict[str, Any]:
        batch = collate_motion(samples, self.max_frames)
        batch["start_xz"] = torch.stack([s["start_xz"] for s in samples]).float()
        for key in ("start_heading", "start_scale", "start_floor"):
            batch[key] = torch.stack([s[key] for s in samples]).float()
        batch["scene_name"] = [s["scene_name"] for s in samples]
        return batch
