"""Shared building blocks for the action families: keyframed curves, root paths, arm swing and
arm overlays, and :func:`locomote` (root path -> footsteps -> whole body)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.ndimage import gaussian_filter1d

from sceneadapt.datamodules.synthetic.skeleton_motion import HANG, Gait, UpperBody, assemble, facing, gait_feet, standing_pelvis_height


@dataclass
class Clip:
    """One generated motion. joints (T, 22, 3) world frame, Y-up, metres; ``slots`` fill the
    caption templates of ``family``; ``locomotion`` marks clips the skating bound applies to."""

    family: str
    joints: np.ndarray
    slots: dict
    locomotion: bool = False


def smooth01(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def keyed(T: int, fps: float, keys: Sequence[tuple[float, object]]) -> np.ndarray:
    """Ease-in/out interpolation through (time s, value) keys -> (T, ...) values, held past the ends."""
    times = np.array([k[0] for k in keys], dtype=np.float64)
    vals = np.stack([np.asarray(k[1], dtype=np.float64) for k in keys])
    t = np.arange(T) / fps
    idx = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    span = np.maximum(times[idx + 1] - times[idx], 1e-9)
    w = smooth01((t - times[idx]) / span).reshape((T,) + (1,) * (vals.ndim - 1))
    return vals[idx] * (1.0 - w) + vals[idx + 1] * w


def speed_profile(T: int, fps: float, keys: Sequence[tuple[float, float]], sigma_s: float = 0.12) -> np.ndarray:
    """Piecewise-linear speed (m/s) through keys, Gaussian-smoothed (no instantaneous jumps)."""
    t = np.arange(T) / fps
    v = np.interp(t, [k[0] for k in keys], [k[1] for k in keys])
    return np.maximum(gaussian_filter1d(v, sigma_s * fps, mode="nearest"), 0.0)


def integrate_path(speed: np.ndarray, direction: np.ndarray, fps: float, start=(0.0, 0.0)) -> np.ndarray:
    """Root (x, z) (T, 2) from speed (T,) along a movement direction (T,) (yaw convention)."""
    step = speed[:, None] * facing(direction) / fps
    return np.asarray(start) + np.concatenate([np.zeros((1, 2)), np.cumsum(step[:-1], 0)])


def arm_blend(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Blend wrist targets (..., 3) (shoulder-relative, +x outwards) from ``a`` to ``b`` by ``w``
    (broadcast to (...)) along an arc about the shoulder: radius, elevation from straight down and
    azimuth are interpolated, so raising an arm sweeps it up instead of folding the elbow through
    the shoulder as a straight-line blend would."""
    a, b, w = np.asarray(a, float), np.asarray(b, float), np.asarray(w, float)
    shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1], w.shape)
    a, b, w = np.broadcast_to(a, shape + (3,)), np.broadcast_to(b, shape + (3,)), np.broadcast_to(w, shape)

    def sph(v):
        r = np.linalg.norm(v, axis=-1)
        return r, np.arccos(np.clip(-v[..., 1] / np.maximum(r, 1e-9), -1, 1)), np.arctan2(v[..., 0], v[..., 2])

    (ra, ea, pa), (rb, eb, pb) = sph(a), sph(b)
    pa = np.where(ea < 0.35, pb, pa)  # a hanging arm has no meaningful azimuth: take the other's
    pb = np.where(eb < 0.35, pa, pb)
    r = ra + (rb - ra) * w
    e = ea + (eb - ea) * w
    p = pa + ((pb - pa + np.pi) % (2 * np.pi) - np.pi) * w
    return np.stack([r * np.sin(e) * np.sin(p), -r * np.cos(e), r * np.sin(e) * np.cos(p)], -1)


def arm_swing(phase: np.ndarray, swing: float, amplitude: float, running: bool) -> np.ndarray:
    """(T, 2, 3) wrist targets swinging opposite to the legs (left arm forward with the right leg)."""
    a_left = np.cos(2.0 * np.pi * (phase - (0.5 + swing)))
    out = np.empty((len(phase), 2, 3))
    for i, a in enumerate((a_left, -a_left)):
        if running:  # elbows bent about 90 degrees, fists swing forward-up / back-down
            out[:, i] = np.stack([np.full_like(a, 0.08), -0.30 + 0.06 * a, 0.14 + amplitude * a], -1)
        else:
            z = 0.03 + amplitude * a
            out[:, i] = np.stack([np.full_like(a, HANG[0]), -np.sqrt(np.maximum(0.25 - z * z, 0.05)), z], -1)
    return out


# Arm overlays a locomotion or standing clip can carry (upper-body variation); their caption
# clauses live in captions.OVERLAY under the same names.
OVERLAYS = ("none", "wave_left", "wave_right", "raise_both", "hands_on_hips", "arms_out")


def apply_overlay(wrist: np.ndarray, overlay: str, fps: float, rng: np.random.Generator) -> np.ndarray:
    """Replace the wrist targets (T, 2, 3) of the arms an overlay drives (eased in over 0.4 s)."""
    if overlay == "none":
        return wrist
    T = len(wrist)
    t = np.arange(T) / fps
    ease = smooth01(t / 0.4)[:, None]
    target = wrist.copy()
    if overlay in ("wave_left", "wave_right"):
        i = 0 if overlay == "wave_left" else 1
        hz = rng.uniform(1.4, 2.2)
        target[:, i] = np.stack([0.20 + 0.11 * np.sin(2 * np.pi * hz * t), np.full(T, 0.36), np.full(T, 0.10)], -1)
    elif overlay == "raise_both":
        target[:] = np.array([0.07, 0.50, 0.06])
    elif overlay == "hands_on_hips":
        target[:] = np.array([-0.03, -0.33, 0.0])
    elif overlay == "arms_out":
        target[:] = np.array([0.52, 0.03, 0.02])
    else:
        raise ValueError(f"unknown arm overlay {overlay!r}")
    return arm_blend(wrist, target, ease)


def locomote(lengths: np.ndarray, fps: float, root_xz: np.ndarray, heading: np.ndarray, gait: Gait,
             rng: np.random.Generator, overlay: str = "none", pelvis_drop: float | np.ndarray = 0.0,
             lean: float | None = None, pad_s: float = 1.0) -> np.ndarray:
    """Whole body (T, 22, 3) walking/running along ``root_xz`` (T, 2) facing ``heading`` (T,).

    The path is extended by ``pad_s`` at both ends (constant-velocity extrapolation) so a clip
    can start and end mid-stride, then cropped back.
    """
    T = len(root_xz)
    pad = int(round(pad_s * fps))
    v0, v1 = root_xz[1] - root_xz[0], root_xz[-1] - root_xz[-2]
    k = np.arange(1, pad + 1)[:, None]
    root = np.concatenate([root_xz[0] - v0 * k[::-1], root_xz, root_xz[-1] + v1 * k])
    head = np.concatenate([np.full(pad, heading[0]), heading, np.full(pad, heading[-1])])
    drop = np.broadcast_to(np.asarray(pelvis_drop, dtype=np.float64), (T,))
    drop = np.concatenate([np.full(pad, drop[0]), drop, np.full(pad, drop[-1])])
    Tp = len(root)
    feet = gait_feet(root, head, fps, lengths, gait)
    speed = np.linalg.norm(np.gradient(root, axis=0), axis=-1) * fps
    speed = gaussian_filter1d(speed, 0.2 * fps, mode="nearest")
    running = gait.swing > 0.5
    base = standing_pelvis_height(lengths) - drop
    if running:  # lowest at mid-stance, highest in flight
        mid = (gait.swing + 1.0) / 2.0
        base = base - 0.035 - 0.03 * np.cos(4.0 * np.pi * (feet.phase - mid))
    upper = UpperBody(Tp)
    upper.pelvis_pitch = (0.04 + 0.035 * np.abs(speed)) if lean is None else np.full(Tp, lean)
    upper.pelvis_pitch = upper.pelvis_pitch + 0.8 * drop
    upper.spine_pitch = 0.04 + 0.02 * np.abs(speed) + 0.4 * drop
    upper.neck_pitch = -0.6 * (upper.pelvis_pitch + upper.spine_pitch)
    s_frac = gait.swing
    upper.pelvis_yaw = 0.08 * np.sin(2 * np.pi * (feet.phase - s_frac)) * np.minimum(speed, 1.5)
    upper.spine_twist = -1.2 * upper.pelvis_yaw
    amp = min(0.05 + 0.07 * float(np.median(speed)), 0.22)
    upper.wrist = apply_overlay(arm_swing(feet.phase, s_frac, amp, running), overlay, fps, rng)
    J = assemble(lengths, root, base, head, feet, upper)
    return J[pad:pad + T]


# HumanML3D's motions were captured on motion-capture stages a few metres across (AMASS), so a clip
# that keeps moving one way is short: the world's locomotion clips last at most STAGE_TRAVEL / speed
# (never under their family's shortest duration). It also keeps the clips inside a local scene grid
# around their start (docs/scene.md, "The local grid").
STAGE_TRAVEL = 5.0  # m


def clip_frames(rng: np.random.Generator, fps: float, lo_s: float = 2.0, hi_s: float = 9.8,
                speed: float | None = None) -> int:
    """A clip length in frames for a duration drawn in [lo_s, hi_s] (HumanML3D: 40..196 feature frames);
    with ``speed`` (m/s) the longest duration is ``STAGE_TRAVEL / speed`` (at least ``lo_s``)."""
    if speed is not None:
        hi_s = max(lo_s, min(hi_s, STAGE_TRAVEL / max(float(speed), 1e-6)))
    return int(round(rng.uniform(lo_s, hi_s) * fps)) + 1
