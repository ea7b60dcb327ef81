"""Stick-figure MP4/GIF renders of a motion, optionally inside its scene (the paper's qualitative
figures: colliding joints in red).

The camera is an orthographic oblique view (azimuth/elevation) that follows the root. The scene is
drawn as its occupancy footprint on the floor, shaded by obstacle height. Frames are rasterised with
Pillow (the raster library matplotlib itself uses) because a per-frame matplotlib redraw costs ~30 ms
while this costs < 1 ms, and written with imageio (ffmpeg from imageio-ffmpeg for MP4, Pillow for GIF).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from sceneadapt.errors import InputError
from sceneadapt.io import atomic_path

# T2M kinematic chain (reference-facts §1.2), drawn as polylines.
_CHAINS = [[0, 2, 5, 8, 11], [0, 1, 4, 7, 10], [0, 3, 6, 9, 12, 15], [9, 14, 17, 19, 21], [9, 13, 16, 18, 20]]
_CHAIN_RGB = [(214, 96, 40), (40, 110, 214), (60, 60, 60), (230, 150, 40), (40, 170, 220)]
SKELETON_RGB = _CHAIN_RGB[2]
COLLISION_RGB = (230, 20, 20)
_BG_RGB = (250, 250, 248)
_GRID_RGB = (215, 215, 212)


def as_joints(motion, abs_root: bool = False) -> np.ndarray:
    """(T, 22, 3) joints from joints or (T, 263) features (recovered with the one FK home)."""
    arr = motion.detach().cpu().numpy() if hasattr(motion, "detach") else np.asarray(motion)
    if arr.ndim == 2 and arr.shape[-1] == 263:
        if not np.isfinite(arr).all():
            raise InputError(None, "features contain NaN/inf")
        from sceneadapt.motion import joints_from_features

        arr = joints_from_features(arr.astype(np.float32), abs_root=abs_root).cpu().numpy()
    if arr.ndim != 3 or arr.shape[1:] != (22, 3):
        raise InputError(None, f"expected joints (T, 22, 3) or features (T, 263), got shape {tuple(arr.shape)}")
    if not np.isfinite(arr).all():
        raise InputError(None, "joints contain NaN/inf")
    return arr.astype(np.float64)


class _Camera:
    """Orthographic oblique projection: world (x, y, z) Y-up -> screen (u right, v up)."""

    def __init__(self, azimuth_deg: float, elevation_deg: float):
        az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
        fwd = np.array([math.sin(az) * math.cos(el), -math.sin(el), math.cos(az) * math.cos(el)])
        right = np.cross(fwd, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        self.basis = np.stack([right, up], axis=1)  # (3, 2)

    def __call__(self, pts: np.ndarray) -> np.ndarray:
        return pts @ self.basis


def _footprint(scene) -> tuple[np.ndarray, np.ndarray] | None:
    """Obstacle footprint of an :class:`~sceneadapt.scene.OccupancyGrid` as floor quads ``(N, 4, 3)``
    and their obstacle heights ``(N,)``, pooled to ~10 cm cells."""
    if scene is None:
        return None
    occ = np.asarray(scene.occupancy, dtype=bool)
    origin = np.asarray(scene.origin, dtype=np.float64)
    spacing = np.broadcast_to(np.asarray(scene.spacing, dtype=np.float64), (3,))
    if occ.ndim != 3:
        raise InputError(None, f"scene occupancy must be (X, Y, Z), got {occ.shape}")
    ys = origin[1] + np.arange(occ.shape[1]) * spacing[1]
    band = (ys > 0.05) & (ys < 2.2)  # ignore the floor slab itself and the ceiling
    col = occ[:, band, :]
    top = col.shape[1] - 1 - np.argmax(col[:, ::-1, :], axis=1)  # highest occupied sample per column
    height = np.where(col.any(1), ys[band][top], 0.0)
    sx, sz = (max(1, int(round(0.1 / spacing[a]))) for a in (0, 2))
    X, Z = (occ.shape[0] // sx) * sx, (occ.shape[2] // sz) * sz
    h = height[:X, :Z].reshape(X // sx, sx, Z // sz, sz).max(axis=(1, 3))
    ii, kk = np.nonzero(h > 0)
    if ii.size == 0:
        return None
    cx, cz = sx * spacing[0], sz * spacing[2]
    x0, z0 = origin[0] + ii * cx - 0.5 * spacing[0], origin[2] + kk * cz - 0.5 * spacing[2]
    zero = np.zeros_like(x0)
    quads = np.stack([np.stack(c, -1) for c in ((x0, zero, z0), (x0 + cx, zero, z0), (x0 + cx, zero, z0 + cz), (x0, zero, z0 + cz))], axis=1)
    return quads, h[ii, kk]


def render_frames(
    joints: np.ndarray,
    scene=None,
    colliding: np.ndarray | None = None,
    size: tuple[int, int] = (480, 480),
    metres_across: float = 4.0,
    azimuth: float = 35.0,
    elevation: float = 25.0,
    title: str | None = None,
) -> list[np.ndarray]:
    """Rasterise (T, 22, 3) joints to a list of (H, W, 3) uint8 frames."""
    from PIL import Image, ImageDraw

    T = joints.shape[0]
    W, H = size
    scale = W / metres_across
    cam = _Camera(azimuth, elevation)
    uv = cam(joints.reshape(-1, 3)).reshape(T, 22, 2)
    # Camera follows the root, smoothed so walking does not shake the picture.
    centre = cam(np.stack([joints[:, 0, 0], np.full(T, 0.9), joints[:, 0, 2]], -1))
    k = min(T, 9)
    centre = np.stack([np.convolve(np.pad(centre[:, i], (k // 2, k - 1 - k // 2), mode="edge"), np.ones(k) / k, "valid") for i in range(2)], -1)
    fp = _footprint(scene)
    if fp is not None:
        fp_uv = cam(fp[0].reshape(-1, 3)).reshape(-1, 4, 2)
        shade = (200 - 120 * np.clip(fp[1] / 2.0, 0, 1)).astype(int)
    # Floor grid every 0.5 m around the whole trajectory.
    lo, hi = joints[:, 0, [0, 2]].min(0) - 3, joints[:, 0, [0, 2]].max(0) + 3
    grid = [np.array([[x, 0, lo[1]], [x, 0, hi[1]]]) for x in np.arange(math.floor(lo[0] * 2) / 2, hi[0], 0.5)]
    grid += [np.array([[lo[0], 0, z], [hi[0], 0, z]]) for z in np.arange(math.floor(lo[1] * 2) / 2, hi[1], 0.5)]
    grid_uv = [cam(g) for g in grid]

    def px(p_uv: np.ndarray, c: np.ndarray) -> list[tuple[float, float]]:
        q = (p_uv - c) * scale
        return [(W / 2 + a, H / 2 - b) for a, b in q.reshape(-1, 2)]

    frames = []
    for t in range(T):
        img = Image.new("RGB", (W, H), _BG_RGB)
        d = ImageDraw.Draw(img)
        c = centre[t]
        for g in grid_uv:
            d.line(px(g, c), fill=_GRID_RGB, width=1)
        if fp is not None:
            vis = np.abs(fp_uv.mean(1) - c).max(1) < metres_across
            for q, s in zip(fp_uv[vis], shade[vis]):
                d.polygon(px(q, c), fill=(int(s), int(s), int(s) + 10))
        for chain, rgb in zip(_CHAINS, _CHAIN_RGB):
            d.line(px(uv[t, chain], c), fill=rgb, width=4, joint="curve")
        r = 3
        for j, (a, b) in enumerate(px(uv[t], c)):
            hit = colliding is not None and bool(colliding[t, j])
            rr = r + 2 if hit else r
            d.ellipse((a - rr, b - rr, a + rr, b + rr), fill=COLLISION_RGB if hit else SKELETON_RGB)
        label = f"{title}  " if title else ""
        d.text((8, 8), f"{label}frame {t + 1}/{T}", fill=(30, 30, 30))
        frames.append(np.asarray(img))
    return frames


def to_video(
    motion,
    path: str | Path,
    scene=None,
    fps: float = 20.0,
    colliding: np.ndarray | None = None,
    abs_root: bool = False,
    title: str | None = None,
    size: tuple[int, int] = (480, 480),
) -> Path:
    """Write an MP4 (``.mp4``) or GIF (``.gif``) of ``motion`` (joints (T, 22, 3) or features (T, 263)).

    ``scene`` is an :class:`~sceneadapt.scene.OccupancyGrid` (drawn as its footprint); ``colliding``
    (T, 22) bool marks joints drawn in red. The file appears only when complete (temp + rename).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise InputError(path, f"unsupported video type {suffix!r} (use .mp4 or .gif)")
    joints = as_joints(motion, abs_root=abs_root)
    if colliding is not None:
        colliding = np.asarray(colliding, dtype=bool)
        if colliding.shape != joints.shape[:2]:
            raise InputError(path, f"colliding mask must be {joints.shape[:2]}, got {colliding.shape}")
    frames = render_frames(joints, scene=scene, colliding=colliding, size=size, title=title)
    import imageio.v3 as iio

    with atomic_path(path) as tmp:
        if suffix == ".gif":
            iio.imwrite(tmp, np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=0)
        else:
            _write_mp4(tmp, frames, fps)
    return path


def _write_mp4(path: Path, frames: Sequence[np.ndarray], fps: float) -> None:
    import imageio.v2 as iio2

    with iio2.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264", macro_block_size=16, pixelformat="yuv420p") as w:
        for f in frames:
            w.append_data(f)
