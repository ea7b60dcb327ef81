"""A tiny TRUMANS-layout directory for tests (docs/facts.md §4.1), written exactly as the release is.

Two scenes (``room_a``, ``room_b``) as (300, 100, 400) bool occupancy grids over x ∈ [−3, 3],
y ∈ [0, 2], z ∈ [−4, 4] m, each with box furniture, and four 30 fps sequences of procedurally
animated T2M-skeleton joints (walking along paths that keep clear of the boxes, plus one short
seated sequence). ``human_joints.npy`` has 24 joints (the first 22 are the body; two extra "hand"
joints are appended, as the release carries more than 22).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sceneadapt.motion.skeleton import T2M_SKELETON
from sceneadapt.scene.voxel import TRUMANS_LAYOUT

FPS = 30

# world-space boxes (x0, y0, z0, x1, y1, z1) per scene
BOXES = {
    "room_a": [(1.2, 0.0, 1.0, 2.2, 0.8, 2.0), (-2.6, 0.0, -3.6, -1.8, 1.9, -2.8)],
    "room_b": [(-2.4, 0.0, 1.6, -1.2, 1.0, 3.0)],
}


@dataclass
class SequenceSpec:
    seg_name: str
    scene: str
    waypoints: list[tuple[float, float]]  # world (x, z) closed loop, walked round at ``speed``
    frames: int
    speed: float = 1.1  # m/s
    seated: bool = False  # pelvis lowered to ~0.45 m, standing still (a sitting posture)
    body_scale: float = 1.0  # the body is this times the T2M skeleton (real TRUMANS bodies are not T2M-sized)


DEFAULT_SEQUENCES = [
    SequenceSpec("seq_walk_a0", "room_a", [(-1.2, -2.0), (0.5, -2.0), (0.5, 2.5), (-1.2, 2.5)], 420),
    SequenceSpec("seq_walk_a1", "room_a", [(0.0, -3.2), (0.6, 0.0), (0.0, 3.2), (-1.0, 0.0)], 800, speed=0.9),
    SequenceSpec("seq_walk_b0", "room_b", [(0.5, -3.0), (2.0, -1.0), (1.5, 3.0), (-0.5, 0.5)], 800, speed=1.2),
    SequenceSpec("seq_sit_b1", "room_b", [(0.5, -1.0), (0.5, -0.9)], 200, speed=0.0, seated=True),
]


@dataclass
class TrumansFixture:
    root: Path
    sequences: list[SequenceSpec]
    starts: list[int]  # first frame of each sequence in the frame-indexed arrays
    bad_frames: np.ndarray  # indices of bad frames
    boxes: dict = field(default_factory=lambda: BOXES)


def rest_pose() -> np.ndarray:
    """(22, 3) T2M target skeleton in its rest pose, facing +Z, feet on y = 0."""
    sk = T2M_SKELETON
    pos = np.zeros((sk.num_joints, 3))
    for j, p in enumerate(sk.parents):
        if p >= 0:
            pos[j] = pos[p] + sk.target_offsets[j]
    pos[:, 1] -= pos[:, 1].min()
    return pos


def _rotate_x(points: np.ndarray, pivot: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    d = points - pivot
    return pivot + np.stack([d[..., 0], c * d[..., 1] - s * d[..., 2], s * d[..., 1] + c * d[..., 2]], -1)


def _descendants(j: int) -> list[int]:
    out = [j]
    for k, p in enumerate(T2M_SKELETON.parents):
        if p in out and k not in out:
            out.append(k)
    return out


def animate(spec: SequenceSpec) -> np.ndarray:
    """(frames, 22, 3) world joints of a walk along ``spec.waypoints`` (facing along the path)."""
    rest = rest_pose() * spec.body_scale
    wp = np.asarray(spec.waypoints + spec.waypoints[:1], dtype=np.float64)
    seg = np.diff(wp, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
    walked = np.arange(spec.frames) * spec.speed / FPS
    dist = np.mod(walked, cum[-1])
    xz = np.stack([np.interp(dist, cum, wp[:, 0]), np.interp(dist, cum, wp[:, 1])], -1)
    # heading from the (smoothed) path tangent: angle from +Z towards +X
    k = np.clip(np.searchsorted(cum, dist, side="right") - 1, 0, len(seg) - 1)
    tangent = seg[k] / np.linalg.norm(seg[k], axis=1, keepdims=True)
    kernel = np.ones(15) / 15
    tx = np.convolve(np.pad(tangent[:, 0], 7, mode="edge"), kernel, "valid")
    tz = np.convolve(np.pad(tangent[:, 1], 7, mode="edge"), kernel, "valid")
    heading = np.arctan2(tx, tz)
    phase = walked / 0.65 * np.pi  # one step per 0.65 m
    legs = {1: _descendants(1), 2: _descendants(2)}
    out = np.empty((spec.frames, 22, 3))
    for t in range(spec.frames):
        pose = rest.copy()
        swing = 0.0 if spec.seated else 0.45 * np.sin(phase[t])
        for hip, sign in ((1, 1.0), (2, -1.0)):
            idx = legs[hip]
            pose[idx] = _rotate_x(pose[idx], rest[hip], -sign * swing)
            knee = idx[1]
            bend = 0.5 * max(0.0, sign * np.sin(phase[t] + np.pi / 2)) if not spec.seated else 1.4
            pose[idx[1:]] = _rotate_x(pose[idx[1:]], pose[knee], bend)
            if spec.seated:
                pose[idx] = _rotate_x(pose[idx], rest[hip], -1.4)
        for shoulder, sign in ((16, 1.0), (17, -1.0)):  # arms swing against the legs
            idx = _descendants(shoulder)
            pose[idx] = _rotate_x(pose[idx], pose[shoulder], sign * 0.6 * swing)
        if spec.seated:
            pose[:, 1] += 0.45 - pose[0, 1]
        else:
            pose[:, 1] -= pose[[7, 8, 10, 11], 1].min()
        c, s = np.cos(heading[t]), np.sin(heading[t])
        x, z = pose[:, 0].copy(), pose[:, 2].copy()
        out[t, :, 0] = c * x + s * z + xz[t, 0]
        out[t, :, 1] = pose[:, 1]
        out[t, :, 2] = -s * x + c * z + xz[t, 1]
    return out


def occupancy(name: str) -> np.ndarray:
    """(300, 100, 400) bool grid of ``BOXES[name]``: samples of the TRUMANS layout inside a box."""
    grid = np.zeros(TRUMANS_LAYOUT.shape, dtype=bool)
    centres = [TRUMANS_LAYOUT.axis_centres(a) for a in range(3)]
    for box in BOXES[name]:
        inside = [(c >= box[a]) & (c <= box[a + 3]) for a, c in enumerate(centres)]
        grid[np.ix_(*inside)] = True
    return grid


def write_trumans_fixture(
    root: str | Path,
    *,
    sequences: list[SequenceSpec] | None = None,
    bad_frames: str | None = "indices",
    bad_span: tuple[int, int] = (1000, 1010),
    extra_joints: int = 2,
    scenes: bool = True,
) -> TrumansFixture:
    """Write the TRUMANS layout under ``root``; ``bad_frames`` = "indices" | "mask" | None.

    ``bad_span`` marks raw frames [a, b) as bad (the default falls inside ``seq_walk_a1``'s second clip).
    ``scenes=False`` skips the (12 MB each) ``Scene/`` grids, for tests of the frame arrays only.
    """
    root = Path(root)
    (root / "Scene").mkdir(parents=True, exist_ok=True)
    sequences = list(DEFAULT_SEQUENCES if sequences is None else sequences)
    scene_names = sorted({s.scene for s in sequences})
    joints, seg, fid, flag, starts = [], [], [], [], []
    n = 0
    rng = np.random.default_rng(0)
    for spec in sequences:
        j = animate(spec)
        hands = j[:, [20, 21]] + rng.normal(0, 0.01, size=(len(j), 2, 3))
        joints.append(np.concatenate([j, hands[:, :extra_joints]], axis=1))
        seg += [spec.seg_name] * spec.frames
        fid.append(np.arange(spec.frames))
        flag += [scene_names.index(spec.scene)] * spec.frames
        starts.append(n)
        n += spec.frames
    np.save(root / "human_joints.npy", np.concatenate(joints).astype(np.float32))
    np.save(root / "seg_name.npy", np.array(seg))
    np.save(root / "frame_id.npy", np.concatenate(fid).astype(np.int64))
    np.save(root / "scene_list.npy", np.array(scene_names))
    np.save(root / "scene_flag.npy", np.array(flag, dtype=np.int64))
    bad = np.arange(*bad_span) if bad_frames else np.zeros(0, dtype=np.int64)
    if bad_frames == "indices":
        np.save(root / "bad_frames.npy", bad.astype(np.int64))
    elif bad_frames == "mask":
        mask = np.zeros(n, dtype=bool)
        mask[bad] = True
        np.save(root / "bad_frames.npy", mask)
    for name in scene_names if scenes else []:
        np.save(root / "Scene" / f"{name}.npy", occupancy(name))
    return TrumansFixture(root, sequences, starts, bad)


_SHARED: TrumansFixture | None = None


def shared_trumans_fixture(tmp_path_factory) -> TrumansFixture:
    """One default fixture per test run (pass pytest's ``tmp_path_factory``), shared by the test
    modules so the scenes' SDF grids are built once (cached in ``cache_dir_for("trumans", root)``)."""
    global _SHARED
    if _SHARED is None or not _SHARED.root.is_dir():
        _SHARED = write_trumans_fixture(tmp_path_factory.getbasetemp() / "trumans_shared" / "trumans")
    return _SHARED
