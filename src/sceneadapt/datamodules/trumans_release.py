"""Reader for the TRUMANS release arrays (docs/facts.md §4.1), shared by the datamodule and the
evaluation-set builder.

Layout read (all frame-indexed arrays have the same length N, 30 fps):

- ``human_joints.npy`` (N, J >= 22, 3) float, Y-up metres, world (scene) frame. Only the first 22 joints
  are used: the SMPL-X body joints share the first-22 SMPL ordering of the T2M skeleton. Another file
  name can be given (``joints_file``); it is opened memory-mapped, so the full release (~GBs) is cheap.
- ``seg_name.npy`` (N,) str/bytes: the segment each frame belongs to. A *sequence* is a contiguous run of
  one ``seg_name`` (a change of ``scene_flag`` inside a run also starts a new sequence).
- ``frame_id.npy`` (N,) int: the frame number inside its recording (used in clip names).
- ``scene_list.npy`` (S,) str/bytes and ``scene_flag.npy`` (N,) int: index into ``scene_list``.
- ``bad_frames.npy`` (optional): either a **bool mask of shape (N,)** (True = bad) or a **1-d integer
  array of frame indices** in [0, N). An integer array is always read as indices, never as a 0/1 mask.
- ``Scene/<name>.npy``: occupancy grids (read by :class:`sceneadapt.scene.OccupancyGrid`).

Out of bounds is solid. A ``Scene/`` grid covers the room (x ∈ [−3, 3], z ∈ [−4, 4] m); TRUMANS' own
loader treats cells outside it as occupied, so a body walking off the grid is inside a wall, not in
free space. :meth:`TrumansRelease.sdf` builds its SDF with ``outside="solid"`` (beyond the x/z faces;
under the floor and above the grid stay free) unless ``outside="free"`` is asked for
(:mod:`sceneadapt.scene.sdf`).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from sceneadapt.errors import InputError
from sceneadapt.io import cache_dir_for, inside_root, load_npy, save_npy
from sceneadapt.motion.kinematics import facing_direction
from sceneadapt.motion.skeleton import T2M_SKELETON

BODY_JOINTS = 22  # the SMPL / T2M body joints every downstream module expects
SDF_CACHE_VERSION = 2  # 2: the outside policy is part of the key


def body_heading(joints: np.ndarray) -> np.ndarray:
    """(T, 22, 3) world joints -> (T,) heading in radians: the angle about +Y from +Z to the body's
    forward direction (forward = (sin h, 0, cos h), :mod:`sceneadapt.scene.local`'s convention), with forward from the hips + shoulders across
    vector in the *correct* order, as HumanML3D's initial face-+Z step (docs/facts.md §1.3 step 3.4)."""
    from sceneadapt.scene.local import heading_from_direction

    forward = facing_direction(np.asarray(joints, dtype=np.float64), T2M_SKELETON.face_joints, reference_hip_order=False)
    return heading_from_direction(forward[:, [0, 2]])


@dataclass(frozen=True)
class TrumansSequence:
    """A contiguous run ``[start, stop)`` of frames of one segment in one scene."""

    seg_name: str
    scene_index: int
    start: int
    stop: int

    def __len__(self) -> int:
        return self.stop - self.start


def _strings(path: Path, arr: np.ndarray) -> np.ndarray:
    if arr.dtype.kind == "S":
        try:
            return np.char.decode(arr, "utf-8")
        except UnicodeDecodeError:
            raise InputError(path, "holds bytes that are not valid UTF-8") from None
    return arr


@dataclass
class TrumansRelease:
    """The validated frame-indexed arrays of a TRUMANS-layout directory (see module docstring)."""

    root: Path
    joints: np.ndarray  # (N, J, 3), memory-mapped; use :meth:`body_joints`
    seg_name: np.ndarray  # (N,) str
    frame_id: np.ndarray  # (N,) int
    scene_list: list[str]
    scene_flag: np.ndarray  # (N,) int
    bad: np.ndarray  # (N,) bool, True = bad frame
    fps: float = 30.0
    cache_dir: Path | None = None  # default sceneadapt.io.cache_dir_for("trumans", root)
    outside: str = "solid"  # SDF policy beyond the Scene/ grid's x/z faces (module docstring)
    _grids: dict = field(default_factory=dict, repr=False)
    _sdfs: dict = field(default_factory=dict, repr=False)

    @classmethod
    def open(
        cls, root: str | Path, joints_file: str = "human_joints.npy", fps: float = 30.0, cache_dir: str | Path | None = None,
        outside: str = "solid",
    ) -> "TrumansRelease":
        """Open and validate ``root``; every fault raises :class:`InputError` naming the file."""
        root = Path(root)
        if not root.is_dir():
            raise InputError(root, "TRUMANS folder not found")
        jpath = inside_root(root, joints_file)
        joints = load_npy(jpath, ndim=3, dtype_kind="f", mmap=True)
        if joints.shape[1] < BODY_JOINTS or joints.shape[2] != 3:
            raise InputError(jpath, f"expected shape (N, J>={BODY_JOINTS}, 3), got {tuple(joints.shape)}")
        n = joints.shape[0]
        if n == 0:
            raise InputError(jpath, "holds no frames")

        def frame_array(name: str, kinds: str) -> tuple[Path, np.ndarray]:
            p = root / name
            arr = load_npy(p, ndim=1, dtype_kind=kinds)
            if arr.shape[0] != n:
                raise InputError(p, f"has {arr.shape[0]} frames but {jpath.name} has {n}")
            return p, arr

        seg_path, seg_name = frame_array("seg_name.npy", "US")
        seg_name = _strings(seg_path, seg_name)
        _, frame_id = frame_array("frame_id.npy", "iu")
        list_path = root / "scene_list.npy"
        scene_list = [str(s) for s in _strings(list_path, load_npy(list_path, ndim=1, dtype_kind="US"))]
        if not scene_list:
            raise InputError(list_path, "lists no scenes")
        flag_path, scene_flag = frame_array("scene_flag.npy", "iu")
        scene_flag = scene_flag.astype(np.int64)
        past = np.flatnonzero((scene_flag < 0) | (scene_flag >= len(scene_list)))
        if past.size:
            i = int(past[0])
            raise InputError(
                flag_path,
                f"frame {i} has scene index {int(scene_flag[i])}, past scene_list.npy ({len(scene_list)} scenes)"
                + (f"; {past.size} such frames" if past.size > 1 else ""),
            )
        bad = cls._read_bad_frames(root / "bad_frames.npy", n)
        cache = Path(cache_dir) if cache_dir is not None else cache_dir_for("trumans", root)
        from sceneadapt.scene.sdf import OUTSIDE_POLICIES

        if outside not in OUTSIDE_POLICIES:
            raise InputError("outside", f"must be one of {OUTSIDE_POLICIES}, got {outside!r}")
        return cls(root, joints, seg_name, frame_id.astype(np.int64), scene_list, scene_flag, bad, fps, cache, outside)

    @staticmethod
    def _read_bad_frames(path: Path, n: int) -> np.ndarray:
        if not path.exists():
            return np.zeros(n, dtype=bool)
        arr = load_npy(path, ndim=1, dtype_kind="biu")
        if arr.dtype.kind == "b":
            if arr.shape[0] != n:
                raise InputError(path, f"bool mask has {arr.shape[0]} frames, expected {n}")
            return arr.copy()
        idx = arr.astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise InputError(path, f"frame index {int(idx.min() if idx.min() < 0 else idx.max())} outside [0, {n})")
        mask = np.zeros(n, dtype=bool)
        mask[idx] = True
        return mask

    def __len__(self) -> int:
        return int(self.joints.shape[0])

    def body_joints(self, start: int = 0, stop: int | None = None, step: int = 1) -> np.ndarray:
        """(T, 22, 3) float32 world-frame joints of frames ``start:stop:step`` (read from the mmap)."""
        return np.asarray(self.joints[start:stop:step, :BODY_JOINTS], dtype=np.float32)

    def sequences(self) -> list[TrumansSequence]:
        """Contiguous runs of one ``seg_name`` (and one scene), in file order."""
        n = len(self)
        change = np.flatnonzero((self.seg_name[1:] != self.seg_name[:-1]) | (self.scene_flag[1:] != self.scene_flag[:-1]))
        bounds = np.concatenate([[0], change + 1, [n]])
        return [
            TrumansSequence(str(self.seg_name[a]), int(self.scene_flag[a]), int(a), int(b))
            for a, b in zip(bounds[:-1], bounds[1:])
        ]

    def scene_path(self, name: str) -> Path:
        return inside_root(self.root, Path("Scene") / f"{name}.npy")

    def occupancy(self, name: str):
        """The scene's :class:`~sceneadapt.scene.OccupancyGrid` (loaded once, kept)."""
        from sceneadapt.scene import OccupancyGrid

        if name not in self._grids:
            self._grids[name] = OccupancyGrid.load(self.scene_path(name))
        return self._grids[name]

    def sdf(self, name: str):
        """The scene's :class:`~sceneadapt.scene.SDFGrid` for metrics, kept in memory (~48 MB per TRUMANS
        scene). Built from the occupancy on first use (seconds per scene) and cached on disk as
        ``<cache_dir>/sdf/<name>-<key>.npy`` (float32, atomic; ``key`` hashes the occupancy file's size
        and mtime); an unwritable cache folder only costs the rebuild."""
        from sceneadapt.scene import SDFGrid

        if name in self._sdfs:
            return self._sdfs[name]
        grid = self.occupancy(name)
        st = self.scene_path(name).stat()
        fingerprint = f"{SDF_CACHE_VERSION}:{self.outside}:{st.st_size}:{st.st_mtime_ns}:{grid.origin.tolist()}:{grid.spacing.tolist()}"
        key = hashlib.sha256(fingerprint.encode()).hexdigest()[:16]
        cached = self.cache_dir / "sdf" / f"{name}-{key}.npy"
        sdf = None
        if cached.is_file():
            try:
                values = load_npy(cached, shape=grid.shape, dtype_kind="f", finite=True)
                sdf = SDFGrid(torch.from_numpy(np.ascontiguousarray(values, dtype=np.float32)),
                              torch.as_tensor(grid.origin, dtype=torch.float64), torch.as_tensor(grid.spacing, dtype=torch.float64),
                              self.outside)
            except InputError:
                sdf = None  # a damaged cache file is rebuilt below
        if sdf is None:
            sdf = SDFGrid.from_occupancy(grid, self.outside)
            try:
                save_npy(cached, sdf.values.cpu().numpy())
            except (InputError, OSError):
                pass
        self._sdfs[name] = sdf
        return sdf


def check_inside_scene(release: "TrumansRelease", seq: TrumansSequence) -> None:
    """A sequence's pelvis must stay inside its ``Scene/`` grid (x and z): outside it the scene is solid,
    so a trajectory that leaves it was not recorded in that scene (wrong scene, or misaligned frames)."""
    grid = release.occupancy(release.scene_list[seq.scene_index])
    lo, hi = grid.layout.sample_bounds
    pelvis = np.asarray(release.joints[seq.start:seq.stop, 0], dtype=np.float64)
    out = (pelvis[:, [0, 2]] < lo[[0, 2]]) | (pelvis[:, [0, 2]] > hi[[0, 2]])
    bad = np.flatnonzero(out.any(-1))
    if bad.size:
        a, b = int(bad[0]), int(bad[-1])
        raise InputError(release.scene_path(release.scene_list[seq.scene_index]),
                         f"does not contain sequence {seq.seg_name!r}: its pelvis leaves the grid on {bad.size} frames "
                         f"(frames {a}-{b} of the sequence, e.g. x, z = {pelvis[a, 0]:.2f}, {pelvis[a, 2]:.2f} m; "
                         f"grid x {lo[0]:.2f}..{hi[0]:.2f}, z {lo[2]:.2f}..{hi[2]:.2f})")
