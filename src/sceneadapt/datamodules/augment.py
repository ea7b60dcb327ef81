"""Mirror augmentation of the TRUMANS training clips: motion and local grid mirrored together.

The HumanML3D convention (:func:`sceneadapt.motion.mirror`): world x negated and left/right joints swapped.
A mirrored clip is a clip of the **x-mirrored room**: its world joints are ``mirror(joints)`` and its
features are recomputed from them (:func:`~sceneadapt.motion.features_from_joints`, which retargets the
swapped bones to the target skeleton, as HumanML3D's mirrored copies are made). Its canonical frame is
its own (:func:`~sceneadapt.motion.canonical_frame` of the mirrored joints): origin ``(−x0, z0)``, heading
``−θ``, and a scale and floor that differ slightly from the original's when the body's left and right
legs differ (the retargeting scale is read off one leg).

**Its grid, exactly.** With ``M = diag(−1, 1, 1)``, ``M · to_world(q'; −x0, z0, −θ, s', f') =
to_world(M q'; x0, z0, θ, s', f')``, so the mirrored room is occupied at the mirrored clip's canonical
point ``q'`` iff the original room is occupied at ``to_world(M q')`` with the original origin and heading
and the mirrored clip's scale and floor. :func:`mirrored_grid` builds that grid from the original room's
SDF on the x-mirrored extent and flips it along x: no resampling, exact for any extent (for a symmetric x
extent and equal scale and floor it is the original grid flipped along x).

Mirrored copies of the training clips are precomputed once and cached next to the clip cache
(``<clip cache>-mirror-<key>.npz``); :class:`MirroredClips` serves a clip's mirrored copy with probability
``mirror_prob``. Val and test clips are never mirrored. A mirrored sample's ``scene_name`` ends in
:data:`MIRROR_SUFFIX`; :meth:`TrumansDataModule.sdf` gives the mirrored room's SDF for such a name
(:func:`mirror_sdf`), so its start pose places it where it belongs.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from sceneadapt.datamodules.trumans_release import TrumansRelease
from sceneadapt.errors import InputError
from sceneadapt.io import atomic_write
from sceneadapt.motion import canonical_frame, features_from_joints, mirror, to_abs_root
from sceneadapt.motion.skeleton import FEET_THRESHOLD
from sceneadapt.scene import LocalGridSpec, SDFGrid

MIRROR_SUFFIX = "~mirrored"  # scene (and clip) names of mirrored samples
MIRROR_CACHE_VERSION = 1
_KEYS = ("features", "grid", "start_xz", "start_heading", "start_scale", "start_floor", "source")


def mirrored_grid(spec: LocalGridSpec, sdf: SDFGrid, origin_xz: Any, heading: Any, scale: Any = 1.0, floor: Any = 0.0) -> torch.Tensor:
    """The mirrored clip's local grid in its own canonical frame (module docstring).

    Args:
        spec: the local grid.
        sdf: the **original** room's SDF grid (world frame).
        origin_xz: ``(*B, 2)`` the original clip's world frame-0 pelvis (x, z).
        heading: ``(*B,)`` the original clip's frame-0 heading (radians).
        scale, floor: the **mirrored** clip's retargeting scale and floor, scalars or ``(*B,)``.

    Returns:
        ``(*B, X, Y, Z)`` float32 0/1.
    """
    (xlo, xhi), y, z = spec.extent
    flipped = LocalGridSpec(spec.shape, ((-xhi, -xlo), y, z), spec.rule)  # cell i's centre is M · (cell X-1-i)'s
    return flipped.grid(sdf, origin_xz, heading, scale, floor).flip(-3)


def mirror_sdf(sdf: SDFGrid) -> SDFGrid:
    """The SDF of the x-mirrored room (world x negated): samples flipped along x, origin moved."""
    origin = sdf.origin.clone()
    origin[0] = -(sdf.origin[0] + (sdf.values.shape[0] - 1) * sdf.spacing[0])
    return SDFGrid(sdf.values.flip(0).contiguous(), origin, sdf.spacing.clone(), sdf.outside)


def room_sdf(release: TrumansRelease, name: str, kept: dict[str, SDFGrid]) -> SDFGrid:
    """``release.sdf(name)``, or for a name ending in :data:`MIRROR_SUFFIX` the mirrored room's (kept in ``kept``)."""
    if not name.endswith(MIRROR_SUFFIX):
        return release.sdf(name)
    if name not in kept:
        kept[name] = mirror_sdf(release.sdf(name[: -len(MIRROR_SUFFIX)]))
    return kept[name]


def _release_frames(release: TrumansRelease, names: set[str]) -> dict[tuple[str, int, int], int]:
    """(seg_name, scene_index, frame_id) -> release frame index, for the sequences named in ``names``."""
    out: dict[tuple[str, int, int], int] = {}
    for seq in release.sequences():
        if seq.seg_name in names:
            for f in range(seq.start, seq.stop):
                out.setdefault((seq.seg_name, seq.scene_index, int(release.frame_id[f])), f)
    return out


def mirror_clips(release: TrumansRelease, arrays: dict[str, np.ndarray], index: np.ndarray, *, step: int,
                 clip_frames: int, grid: LocalGridSpec, feet_threshold: float = FEET_THRESHOLD) -> dict[str, np.ndarray]:
    """Mirrored copies of the clips ``index`` of a preprocessing's ``arrays``
    (:func:`~sceneadapt.datamodules.trumans.preprocess_release`), from the release's joints.

    Returns K = len(index) rows: ``features`` (K, L, 263) float32 raw abs-root, ``grid`` (K, *grid.shape)
    bool, ``start_xz`` (K, 2), ``start_heading``, ``start_scale``, ``start_floor`` (K,) — the mirrored clip's
    canonical frame in the mirrored room — and ``source`` (K,) the row of ``arrays`` each copies.
    """
    index = np.asarray(index, np.int64)
    frames = _release_frames(release, {str(arrays["seg_name"][k]) for k in index})
    feats, frame_rows = [], []
    for k in index:
        first = frames[(str(arrays["seg_name"][k]), int(arrays["scene_index"][k]), int(arrays["frame_id"][k]))]
        joints = mirror(release.body_joints(first, first + step * clip_frames + 1, step))
        name = f"{arrays['seg_name'][k]}@{int(arrays['frame_id'][k])}{MIRROR_SUFFIX}"
        feats.append(to_abs_root(features_from_joints(joints, feet_threshold, where=f"{release.root.name}:{name}")).astype(np.float32))
        f = canonical_frame(joints)
        frame_rows.append((*f.origin_xz, f.heading, f.scale, f.floor))
    rows = np.asarray(frame_rows, np.float64).reshape(-1, 5)
    grids = np.zeros((len(index), *grid.shape), dtype=bool)
    scene_index = arrays["scene_index"][index]
    for s in np.unique(scene_index):  # batched per room, as the originals' grids
        sdf = release.sdf(release.scene_list[int(s)])
        sel = np.flatnonzero(scene_index == s)
        for chunk in np.array_split(sel, max(1, int(np.ceil(len(sel) / 64)))):
            k = index[chunk]
            g = mirrored_grid(grid, sdf, arrays["start_xz"][k].astype(np.float64), arrays["start_heading"][k].astype(np.float64),
                              rows[chunk, 3], rows[chunk, 4])
            grids[chunk] = g.cpu().numpy() > 0.5
    return {
        "features": np.stack(feats) if feats else np.zeros((0, clip_frames, 263), np.float32),
        "grid": grids,
        "start_xz": rows[:, :2].astype(np.float32),
        "start_heading": rows[:, 2].astype(np.float32),
        "start_scale": rows[:, 3].astype(np.float32),
        "start_floor": rows[:, 4].astype(np.float32),
        "source": index,
    }


def mirror_cache_path(clip_cache: Path, arrays: dict[str, np.ndarray], index: np.ndarray) -> Path:
    """Next to the clip cache, keyed by it and by which clips are mirrored (the training split's)."""
    names = [f"{arrays['seg_name'][k]}@{int(arrays['frame_id'][k])}:{int(arrays['scene_index'][k])}" for k in index]
    key = json.dumps({"version": MIRROR_CACHE_VERSION, "clips": clip_cache.name, "index": names})
    return clip_cache.with_name(f"{clip_cache.stem}-mirror-{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz")


def load_or_build_mirrors(release: TrumansRelease, arrays: dict[str, np.ndarray], index: np.ndarray, clip_cache: Path, *,
                          step: int, clip_frames: int, grid: LocalGridSpec) -> dict[str, np.ndarray]:
    """:func:`mirror_clips` of ``index``, read from its cache when it is there and whole, else built and cached."""
    path = mirror_cache_path(clip_cache, arrays, index)
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                out = {k: z[k] for k in z.files}
            if set(_KEYS) <= set(out) and np.array_equal(out["source"], index):
                return out
        except (OSError, ValueError, EOFError):
            pass  # a damaged cache is rebuilt
    out = mirror_clips(release, arrays, index, step=step, clip_frames=clip_frames, grid=grid)
    try:
        with atomic_write(path) as f:
            np.savez(f, **out)
    except (InputError, OSError) as e:
        warnings.warn(f"TRUMANS mirror cache not written ({e}); the next setup mirrors again", stacklevel=2)
    return out


def check_mirror_prob(mirror_prob: float) -> float:
    if not 0.0 <= float(mirror_prob) <= 1.0:
        raise InputError("mirror_prob", f"must be in [0, 1], got {mirror_prob}")
    return float(mirror_prob)


class MirroredClips(Dataset):
    """A training split's :class:`~sceneadapt.datamodules.trumans.TrumansClips` (``base``), each sample
    replaced by its mirrored copy with probability ``mirror_prob`` (drawn from torch's generator, so seeding
    the run seeds it). Same sample fields; a mirrored one has ``name`` and ``scene_name`` ending in
    :data:`MIRROR_SUFFIX` and its own start pose."""

    def __init__(self, base: Dataset, mirrors: dict[str, np.ndarray], mirror_prob: float):
        self.base, self.mirrors, self.mirror_prob = base, mirrors, check_mirror_prob(mirror_prob)
        self.index = base.index
        self.row = {int(k): i for i, k in enumerate(mirrors["source"])}

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, i: int) -> dict[str, Any]:
        sample = self.base[i]
        if self.mirror_prob == 0.0 or float(torch.rand(())) >= self.mirror_prob:
            return sample
        m, r = self.mirrors, self.row[int(self.index[i])]
        sample.update(
            motion=torch.from_numpy(self.base.normalizer.normalize(m["features"][r])),
            scene=torch.from_numpy(m["grid"][r].astype(np.float32))[None],
            start_xz=torch.from_numpy(m["start_xz"][r]),
            start_heading=torch.tensor(float(m["start_heading"][r])),
            start_scale=torch.tensor(float(m["start_scale"][r])),
            start_floor=torch.tensor(float(m["start_floor"][r])),
            name=sample["name"] + MIRROR_SUFFIX,
            scene_name=sample["scene_name"] + MIRROR_SUFFIX,
        )
        return sample
