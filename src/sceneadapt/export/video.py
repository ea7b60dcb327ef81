"""Stick-figure MP4/GIF renders of a motion, optionally inside its scene (the paper's qualitative
figures: colliding joints in red).

The camera is an orthographic oblique view (azimuth/elevation) that follows the root. The scene is
drawn as its occupancy footprint on the floor, shaded by obstacle height. Frames are rasterised with
Pillow (the raster library matplotlib itself uses; a per-frame matplotlib redraw costs ~30 ms, this
well under 1 ms) into palette ("P") images with one fixed palette, so:

* the static part (floor grid, footprint) is drawn once on a canvas covering the whole camera path;
  an orthographic camera that follows the root only translates the picture, so each frame is a crop
  of that canvas plus the skeleton;
* GIF frames need no colour quantisation (the slow part of GIF writing): Pillow writes the indices;
* MP4 frames are the palette looked up to RGB and encoded by ffmpeg (imageio-ffmpeg, libx264).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np

from sceneadapt.errors import InputError
from sceneadapt.export.motion_input import as_joints, check_fps, check_suffix, output_errors
from sceneadapt.export.scene_geometry import Footprint, footprint
from sceneadapt.io import atomic_path
from sceneadapt.motion import T2M_SKELETON

__all__ = ["CHAINS", "CHAIN_RGB", "COLLISION_RGB", "SKELETON_RGB", "as_joints", "iter_frames", "render_frames", "to_video"]

# The T2M kinematic chains (right leg, left leg, spine, right arm, left arm), drawn as polylines.
CHAINS = [list(c) for c in T2M_SKELETON.kinematic_chain]
CHAIN_RGB = [(214, 96, 40), (40, 110, 214), (60, 60, 60), (230, 150, 40), (40, 170, 220)]
SKELETON_RGB = CHAIN_RGB[2]
COLLISION_RGB = (230, 20, 20)
_BG_RGB = (250, 250, 248)
_GRID_RGB = (215, 215, 212)
_TEXT_RGB = (30, 30, 30)

# palette indices
_BG, _GRID, _TEXT, _COLLISION = 0, 1, 2, 3
_CHAIN0 = 4  # 4..8: the chains; joints use the spine colour
_SHADE0, _SHADES = 16, 32  # 16..47: footprint shades, low obstacles light, tall ones dark
_MAX_CANVAS_PIXELS = 40_000_000  # beyond this (a very long walk), draw the background per frame


def _palette() -> np.ndarray:
    pal = np.zeros((256, 3), np.uint8)
    pal[[_BG, _GRID, _TEXT, _COLLISION]] = [_BG_RGB, _GRID_RGB, _TEXT_RGB, COLLISION_RGB]
    pal[_CHAIN0 : _CHAIN0 + len(CHAIN_RGB)] = CHAIN_RGB
    s = np.linspace(200, 80, _SHADES).astype(np.uint8)
    pal[_SHADE0 : _SHADE0 + _SHADES] = np.stack([s, s, np.minimum(s.astype(int) + 10, 255)], -1)
    return pal


PALETTE = _palette()
_PALETTE_LIST = PALETTE.reshape(-1).tolist()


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


def _smooth(x: np.ndarray, k: int) -> np.ndarray:
    """(T, D) moving average over ``k`` frames (edges held), so walking does not shake the camera."""
    k = min(len(x), k)
    pad = np.pad(x, ((k // 2, k - 1 - k // 2), (0, 0)), mode="edge")
    c = np.cumsum(np.concatenate([np.zeros((1, x.shape[1])), pad]), axis=0)
    return (c[k:] - c[:-k]) / k


def _draw_background(draw, to_px, grid_uv: list[np.ndarray], fp_uv: np.ndarray | None,
                     shade: np.ndarray | None) -> None:
    for g in grid_uv:
        draw.line(to_px(g), fill=_GRID, width=1)
    if fp_uv is not None:
        for q, s in zip(fp_uv, shade):
            draw.polygon(to_px(q), fill=int(s))


def render_frames(
    joints: np.ndarray,
    scene=None,
    colliding: np.ndarray | None = None,
    size: tuple[int, int] = (480, 480),
    metres_across: float = 4.0,
    azimuth: float = 35.0,
    elevation: float = 25.0,
    title: str | None = None,
    *,
    indexed: bool = False,
) -> list[np.ndarray]:
    """Rasterise (T, 22, 3) joints to a list of (H, W, 3) uint8 RGB frames (``indexed``: (H, W)
    uint8 indices into :data:`PALETTE`). ``scene``: an OccupancyGrid or mesh-like (footprint drawn)
    or a precomputed :class:`~sceneadapt.export.scene_geometry.Footprint`; ``colliding`` (T, 22) bool."""
    return list(iter_frames(joints, scene, colliding, size, metres_across, azimuth, elevation, title, indexed=indexed))


def iter_frames(
    joints: np.ndarray,
    scene=None,
    colliding: np.ndarray | None = None,
    size: tuple[int, int] = (480, 480),
    metres_across: float = 4.0,
    azimuth: float = 35.0,
    elevation: float = 25.0,
    title: str | None = None,
    *,
    indexed: bool = False,
) -> Iterator[np.ndarray]:
    """:func:`render_frames` one frame at a time (the MP4 writer encodes while the next is drawn)."""
    from PIL import Image, ImageDraw

    joints = np.asarray(joints, dtype=np.float64)
    T = joints.shape[0]
    W, H = size
    scale = W / metres_across
    cam = _Camera(azimuth, elevation)
    uv = cam(joints.reshape(-1, 3)).reshape(T, 22, 2)
    centre = _smooth(cam(np.stack([joints[:, 0, 0], np.full(T, 0.9), joints[:, 0, 2]], -1)), 9)
    fp = scene if isinstance(scene, Footprint) or scene is None else footprint(scene)
    fp_uv = shade = None
    if fp is not None:
        fp_uv = cam(fp.quads().reshape(-1, 3)).reshape(-1, 4, 2)
        shade = _SHADE0 + np.clip(fp.height / 2.0 * (_SHADES - 1), 0, _SHADES - 1).astype(int)
    # Floor grid every 0.5 m around the whole trajectory.
    lo, hi = joints[:, 0, [0, 2]].min(0) - 3, joints[:, 0, [0, 2]].max(0) + 3
    grid = [np.array([[x, 0, lo[1]], [x, 0, hi[1]]]) for x in np.arange(math.floor(lo[0] * 2) / 2, hi[0], 0.5)]
    grid += [np.array([[lo[0], 0, z], [hi[0], 0, z]]) for z in np.arange(math.floor(lo[1] * 2) / 2, hi[1], 0.5)]
    grid_uv = [cam(g) for g in grid]

    # Screen pixel of uv p for a view centred on uv c: (W/2 + (p-c)_u s, H/2 - (p-c)_v s). Offsets
    # are whole pixels, so a frame is exactly a crop of a canvas drawn once.
    corner = np.floor(centre * scale - np.array([W / 2, -H / 2])).astype(np.int64)  # (T, 2): u0, v0 in px
    c_lo, c_hi = corner.min(0), corner.max(0)
    canvas_w, canvas_h = int(c_hi[0] - c_lo[0]) + W, int(c_hi[1] - c_lo[1]) + H
    use_canvas = canvas_w * canvas_h <= _MAX_CANVAS_PIXELS

    def px_at(u0: float, v0: float):
        def to_px(p_uv: np.ndarray) -> list[tuple[float, float]]:
            q = p_uv.reshape(-1, 2) * scale
            return list(zip((q[:, 0] - u0).tolist(), (v0 - q[:, 1]).tolist()))
        return to_px

    if use_canvas:  # canvas pixel (0, 0) is uv-pixel (c_lo[0], c_hi[1])
        canvas = Image.new("P", (canvas_w, canvas_h), _BG)
        _draw_background(ImageDraw.Draw(canvas), px_at(c_lo[0], c_hi[1]), grid_uv, fp_uv, shade)
        canvas_arr = np.asarray(canvas)
    label = f"{title}  " if title else ""
    for t in range(T):
        u0, v0 = corner[t]
        if use_canvas:
            x, y = int(u0 - c_lo[0]), int(c_hi[1] - v0)
            img = Image.frombytes("P", (W, H), canvas_arr[y : y + H, x : x + W].tobytes())
            d = ImageDraw.Draw(img)
        else:
            img = Image.new("P", (W, H), _BG)
            d = ImageDraw.Draw(img)
            _draw_background(d, px_at(u0, v0), grid_uv, fp_uv, shade)
        to_px = px_at(u0, v0)
        pts = to_px(uv[t])
        for k, chain in enumerate(CHAINS):
            d.line([pts[j] for j in chain], fill=_CHAIN0 + k, width=4, joint="curve")
        for j, (a, b) in enumerate(pts):
            hit = colliding is not None and bool(colliding[t, j])
            r = 5 if hit else 3
            d.ellipse((a - r, b - r, a + r, b + r), fill=_COLLISION if hit else _CHAIN0 + 2)
        d.text((8, 8), f"{label}frame {t + 1}/{T}", fill=_TEXT)
        if indexed:
            yield np.asarray(img)
        else:
            img.putpalette(_PALETTE_LIST)
            yield np.asarray(img.convert("RGB"))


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

    ``scene`` is an :class:`~sceneadapt.scene.OccupancyGrid` or a mesh-like scene (its footprint is
    drawn); ``colliding`` (T, 22) bool marks joints drawn in red (compute it with
    :func:`~sceneadapt.export.scene_geometry.colliding_joints`). ``size`` (W, H) must be multiples
    of 16 (the H.264 macroblock). The file appears only when complete (temp + rename).
    """
    path = check_suffix(path, (".mp4", ".gif"))
    fps = check_fps(fps, path)
    if len(size) != 2 or any(int(s) != s or s < 16 or s % 16 for s in size):
        raise InputError(path, f"video size must be two multiples of 16 (>= 16), got {tuple(size)}")
    joints = as_joints(motion, abs_root=abs_root, where=path)
    if colliding is not None:
        colliding = np.asarray(colliding, dtype=bool)
        if colliding.shape != joints.shape[:2]:
            raise InputError(path, f"colliding mask must be {joints.shape[:2]}, got {colliding.shape}")
    gif = path.suffix.lower() == ".gif"
    frames = iter_frames(joints, scene=scene, colliding=colliding, size=tuple(int(s) for s in size),
                         title=title, indexed=gif)
    with output_errors(path), atomic_path(path) as tmp:
        if gif:
            _write_gif(tmp, list(frames), fps)
        else:  # streamed: ffmpeg (its own process) encodes frame t while frame t+1 is drawn
            _write_mp4(tmp, frames, tuple(int(s) for s in size), fps)
    return path


def _write_gif(path: Path, frames: Sequence[np.ndarray], fps: float) -> None:
    from PIL import Image

    imgs = []
    for f in frames:
        im = Image.frombytes("P", (f.shape[1], f.shape[0]), f.tobytes())
        im.putpalette(_PALETTE_LIST)
        imgs.append(im)
    # one palette for every frame: no quantisation; 10 ms is the GIF delay unit
    imgs[0].save(path, format="GIF", save_all=True, append_images=imgs[1:], duration=max(20, round(100 / fps) * 10),
                 loop=0, optimize=False)


def _write_mp4(path: Path, frames: Iterable[np.ndarray], size: tuple[int, int], fps: float) -> None:
    import imageio_ffmpeg

    w, h = size
    writer = imageio_ffmpeg.write_frames(
        str(path), (w, h), fps=fps, codec="libx264", pix_fmt_out="yuv420p", macro_block_size=16,
        # superfast: ~20% faster to encode than veryfast, about twice the (still small) file
        output_params=["-preset", "superfast", "-crf", "23", "-movflags", "+faststart", "-f", "mp4"],
    )
    writer.send(None)  # start ffmpeg
    try:
        for f in frames:
            writer.send(np.ascontiguousarray(f))
    finally:
        writer.close()
