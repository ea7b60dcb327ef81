"""BVH motion capture -> T2M joints and HumanML3D features.

``load_bvh`` parses a BVH file and runs its forward kinematics; ``bvh_to_t2m`` maps the skeleton
to the 22 T2M joints (:mod:`~sceneadapt.motion.bvh_maps`), turns it Y-up, converts it to metres
and resamples it to 20 fps. ``sceneadapt import-bvh in.bvh out/`` writes the HumanML3D files.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from sceneadapt.errors import InputError
from sceneadapt.limits import check_limit
from sceneadapt.motion.bvh_maps import map_to_t2m
from sceneadapt.motion.kinematics import UP
from sceneadapt.motion.quaternion import qbetween, qrot
from sceneadapt.motion.skeleton import FPS, T2M_SKELETON

_AXES = {"x": 0, "y": 1, "z": 2}
MAX_FPS = 1000.0  # output frame rates above this are a typo, not a dataset
# metres per file unit we recognise, tried against the skeleton's size (see detect_unit)
UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}
# CMU's ASF-derived BVH files measure in (1/0.45) inch (ASF "length 0.45"); tried for CMU only
CMU_UNIT = 0.0254 / 0.45
# a unit is accepted when it makes the skeleton this many times the target's size (≈ 1.25-2.1 m tall)
PLAUSIBLE_SIZE = (0.8, 1.35)
# target leg (hip-knee-ankle, mean of both sides) + pelvis-to-head chain length, metres
_TARGET_SIZE = float(
    T2M_SKELETON.target_bone_lengths[[4, 7, 5, 8]].sum() / 2 + T2M_SKELETON.target_bone_lengths[[3, 6, 9, 12, 15]].sum()
)


@dataclass
class BvhSkeleton:
    names: list[str]
    parents: list[int]  # -1 for the root
    offsets: np.ndarray  # (J, 3)
    channels: list[list[str]]  # per joint, e.g. ["Xposition", ..., "Zrotation"]


def _parse_hierarchy(lines: list[str], where: str) -> tuple[BvhSkeleton, int]:
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []
    stack: list[int] = []  # open joints (-2 marks an End Site block)
    pending: int | None = None
    for i, raw in enumerate(lines):
        tokens = raw.split()
        if not tokens:
            continue
        head = tokens[0].upper()
        try:
            if head in ("ROOT", "JOINT"):
                if head == "ROOT" and names:
                    raise InputError(where, f"line {i + 1}: more than one ROOT (multiple skeletons are not supported)")
                names.append(" ".join(t for t in tokens[1:] if t != "{"))
                parents.append(stack[-1] if stack else -1)
                offsets.append([0.0, 0.0, 0.0])
                channels.append([])
                pending = len(names) - 1
            elif head == "END":
                pending = -2
            elif head == "{":
                if pending is None:
                    raise InputError(where, f"line {i + 1}: '{{' without a joint")
                stack.append(pending)
                pending = None
            elif head == "}":
                if not stack:
                    raise InputError(where, f"line {i + 1}: unbalanced '}}'")
                stack.pop()
            elif head == "OFFSET":
                if stack and stack[-1] >= 0:
                    offsets[stack[-1]] = [float(v) for v in tokens[1:4]]
                if len(tokens) < 4:
                    raise ValueError
            elif head == "CHANNELS":
                n = int(tokens[1])
                if len(tokens) != n + 2 or not stack or stack[-1] < 0:
                    raise ValueError
                channels[stack[-1]] = tokens[2:]
            elif head == "MOTION":
                if stack or not names:
                    raise InputError(where, "HIERARCHY is incomplete before MOTION")
                return BvhSkeleton(names, parents, np.array(offsets), channels), i
            elif head != "HIERARCHY":
                raise InputError(where, f"line {i + 1}: unexpected {tokens[0]!r} in HIERARCHY")
        except ValueError:
            raise InputError(where, f"line {i + 1}: malformed {tokens[0]} line") from None
    raise InputError(where, "no MOTION block (file truncated?)")


def _parse_motion(lines: list[str], start: int, skel: BvhSkeleton, where: str) -> tuple[np.ndarray, float]:
    header: dict[str, str] = {}
    i = start + 1
    while i < len(lines) and len(header) < 2:
        line = lines[i].strip()
        i += 1
        if not line:
            continue
        key, _, value = line.partition(":")
        header[key.strip().lower()] = value.strip()
    try:
        num_frames = int(header["frames"])
        frame_time = float(header["frame time"])
    except (KeyError, ValueError):
        raise InputError(where, "MOTION block lacks valid 'Frames:' and 'Frame Time:' lines (truncated?)") from None
    if num_frames < 1 or not (frame_time > 0 and np.isfinite(frame_time)):
        raise InputError(where, f"MOTION header has Frames: {num_frames}, Frame Time: {frame_time}")
    # resampling allocates duration x fps frames: a huge Frame Time would ask for terabytes
    check_limit(where, num_frames * frame_time, "SCENEADAPT_MAX_BVH_SECONDS",
                f"Frames: {num_frames} x Frame Time: {frame_time:g}")
    width = sum(len(c) for c in skel.channels)
    try:
        values = np.array(" ".join(lines[i:]).split(), dtype=np.float64)
    except ValueError:
        raise InputError(where, "MOTION block holds a non-numeric value") from None
    expected = num_frames * width
    if values.size < expected:
        raise InputError(where, f"MOTION block truncated: header says {num_frames} frames × {width} channels, "
                                f"found {values.size // width} complete frames")
    if values.size > expected:
        raise InputError(
            where, f"MOTION block holds {values.size} values, more than {num_frames} frames × {width} channels"
        )
    if not np.isfinite(values).all():
        raise InputError(where, "MOTION block holds NaN/inf values")
    return values.reshape(num_frames, width), 1.0 / frame_time


def _forward_kinematics(skel: BvhSkeleton, motion: np.ndarray, where: str) -> np.ndarray:
    """(T, C) channel values -> (T, J, 3) global joint positions (file units and axes)."""
    T, J = len(motion), len(skel.names)
    pos = np.zeros((T, J, 3))
    rot = np.zeros((T, J, 3, 3))
    col = 0
    for j in range(J):
        chans = skel.channels[j]
        values = motion[:, col:col + len(chans)]
        col += len(chans)
        local_t = np.broadcast_to(skel.offsets[j], (T, 3)).copy()
        rot_axes, rot_cols = "", []
        for k, name in enumerate(chans):
            axis, kind = name[0].lower(), name[1:].lower()
            if axis not in _AXES or kind not in ("position", "rotation"):
                raise InputError(where, f"joint {skel.names[j]}: unknown channel {name!r}")
            if kind == "position":  # position channels give the joint's local translation
                local_t[:, _AXES[axis]] = values[:, k]
            else:
                rot_axes += axis.upper()
                rot_cols.append(k)
        # channels list rotations outermost first: R = R_c1 · R_c2 · R_c3 (intrinsic order)
        local_r = np.eye(3)
        if rot_axes:
            local_r = Rotation.from_euler(rot_axes, values[:, rot_cols], degrees=True).as_matrix()
        p = skel.parents[j]
        if p < 0:
            pos[:, j], rot[:, j] = local_t, local_r
        else:
            pos[:, j] = pos[:, p] + np.einsum("tij,tj->ti", rot[:, p], local_t)
            rot[:, j] = rot[:, p] @ local_r
    return pos


def read_bvh(path: str | os.PathLike) -> tuple[BvhSkeleton, np.ndarray, float]:
    """Parse a BVH file: (skeleton, (T, C) channel values, fps). Faults raise InputError."""
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise InputError(where, "file not found") from None
    except (UnicodeDecodeError, OSError) as e:
        raise InputError(where, f"not a readable BVH text file ({type(e).__name__})") from None
    lines = text.splitlines()
    if not lines or lines[0].strip().upper() != "HIERARCHY":
        raise InputError(where, "not a BVH file (first line is not HIERARCHY)")
    skel, motion_line = _parse_hierarchy(lines, where)
    motion, fps = _parse_motion(lines, motion_line, skel, where)
    return skel, motion, fps


def load_bvh(path: str | os.PathLike) -> tuple[np.ndarray, list[str], float]:
    """BVH file -> (joints (T, J, 3) float64 in the file's units and axes, joint names, fps)."""
    skel, motion, fps = read_bvh(path)
    return _forward_kinematics(skel, motion, str(path)), skel.names, fps


def detect_up(joints: np.ndarray) -> np.ndarray:
    """(T, 22, 3) T2M-ordered joints -> the signed coordinate axis (3,) pointing from feet to head."""
    ankles = joints[:, [T2M_SKELETON.feet_left[0], T2M_SKELETON.feet_right[0]]].mean(1)
    v = np.median(joints[:, T2M_SKELETON.index("head")] - ankles, axis=0)
    axis = int(np.argmax(np.abs(v)))
    return np.eye(3)[axis] * np.sign(v[axis])


def skeleton_size(joints: np.ndarray) -> float:
    """Median over frames of the mean leg length (hip-knee-ankle) plus the pelvis-to-head chain."""
    def chain(idx: list[int]) -> np.ndarray:
        return np.linalg.norm(np.diff(joints[:, idx], axis=1), axis=-1).sum(1)

    legs = (chain([1, 4, 7]) + chain([2, 5, 8])) / 2
    return float(np.median(legs + chain([0, 3, 6, 9, 12, 15])))


def detect_unit(joints: np.ndarray, family: str | None = None) -> tuple[str, float]:
    """(name, metres per unit) for (T, 22, 3) joints in file units.

    The unit of :data:`UNITS` (plus :data:`CMU_UNIT` for CMU skeletons) that brings the
    skeleton's size nearest the T2M target's, if that size is plausible for a person
    (:data:`PLAUSIBLE_SIZE`); otherwise the file's unit is unknown (retargeted and cartoon rigs
    are) and the skeleton is scaled to the target's size (``"fit"``).
    """
    size = skeleton_size(joints)
    units = UNITS | ({"cmu": CMU_UNIT} if family == "CMU" else {})
    name = min(units, key=lambda u: abs(np.log(size * units[u] / _TARGET_SIZE)))
    if PLAUSIBLE_SIZE[0] <= size * units[name] / _TARGET_SIZE <= PLAUSIBLE_SIZE[1]:
        return name, units[name]
    return "fit", _TARGET_SIZE / size


def resample(joints: np.ndarray, src_fps: float, fps: float) -> np.ndarray:
    """(T, J, 3) at ``src_fps`` -> ``fps``: every n-th frame when the ratio is (within 1%) an
    integer n, as the reference downsamples AMASS; otherwise linear interpolation in time."""
    ratio = src_fps / fps
    n = round(ratio)
    if n >= 1 and abs(ratio - n) <= 0.01 * n:
        return joints[::n]
    src_t = np.arange(len(joints)) / src_fps
    dst_t = np.arange(0.0, src_t[-1] + 1e-9, 1.0 / fps)
    flat = joints.reshape(len(joints), -1)
    out = np.stack([np.interp(dst_t, src_t, flat[:, k]) for k in range(flat.shape[1])], axis=1)
    return out.reshape((len(dst_t),) + joints.shape[1:])


def bvh_to_t2m(
    path: str | os.PathLike, fps: float = FPS, *, unit_scale: float | None = None, up_axis: str | None = None
) -> np.ndarray:
    """BVH file -> (T, 22, 3) float32 T2M joints: Y up, metres, ``fps`` frames/s, lowest point at y = 0.

    ``unit_scale`` (metres per file unit) and ``up_axis`` (``"y"``, ``"z"``, ``"-z"``, ...)
    override the detection: up is the axis from the ankles to the head (:func:`detect_up`), the
    unit comes from the skeleton's size (:func:`detect_unit`).
    """
    return convert_bvh(path, fps, unit_scale, up_axis)[0]


def convert_bvh(
    path: str | os.PathLike, fps: float, unit_scale: float | None, up_axis: str | None
) -> tuple[np.ndarray, str]:
    """:func:`bvh_to_t2m` plus a one-line description of what was detected."""
    where = str(path)
    if not (np.isfinite(fps) and 0 < fps <= MAX_FPS):
        raise InputError("--fps", f"must be a frame rate in (0, {MAX_FPS:g}], got {fps:g}")
    skel, motion, src_fps = read_bvh(path)
    raw = _forward_kinematics(skel, motion, where)
    joints, family = map_to_t2m(raw, skel.names, skel.parents, where)
    if up_axis is None:
        up = detect_up(joints)
    else:
        key = up_axis.lower().lstrip("+-")
        if key not in _AXES:
            raise InputError(where, f"up axis must be one of x, y, z, -x, -y, -z; got {up_axis!r}")
        up = np.eye(3)[_AXES[key]] * (-1.0 if up_axis.startswith("-") else 1.0)
    joints = qrot(qbetween(up, UP)[None, None], joints)
    unit, scale = ("given", unit_scale) if unit_scale is not None else detect_unit(joints, family)
    if not (scale > 0 and np.isfinite(scale)):
        raise InputError(where, f"unit scale must be a positive finite number, got {scale}")
    joints = resample(joints * scale, src_fps, fps)
    if len(joints) < 2:
        raise InputError(where, f"clip is {len(joints)} frame(s) long at {fps:g} fps; need at least 2")
    joints[..., 1] -= joints[..., 1].min()
    axis = "xyz"[int(np.argmax(np.abs(up)))]
    sign = "-" if up.sum() < 0 else "+"
    info = f"{family} skeleton, {sign}{axis} up, unit {unit} ({scale:.4g} m), {src_fps:.4g} -> {fps:g} fps"
    return joints.astype(np.float32), info


# ---------------------------------------------------------------------------------------------
# CLI: sceneadapt import-bvh in.bvh out_dir/


