"""``to_bvh``: a motion as a 22-joint SMPL-order BVH (Y up, metres) that Blender and other DCC
tools import, and that :func:`sceneadapt.motion.load_bvh` reads back to the same joints.

Layout: the skeleton of ``shared/data/bvh/smpl22_template.bvh`` (SMPL joint order under BVH names,
``Hips`` root with 6 channels, ``Zrotation Yrotation Xrotation`` per joint, End Sites at the toes,
head and hands), rest pose a T-pose; rotations from :mod:`sceneadapt.export.rig` (the motion
package's IK, one home). ``translations`` decides the non-root position channels:

* ``"root"``: rotations only (what retargeting tools want); exact for rigid skeletons (every
  dataset clip), off by :attr:`~sceneadapt.export.rig.Rig.rigid_error` otherwise.
* ``"all"``: every joint also carries ``X/Y/Zposition`` channels holding its exact per-frame offset,
  so any joints (generated motion, whose bone lengths drift) come back exactly.
* ``"auto"`` (default): ``"root"`` when its error is within ``tolerance`` (1 mm), else ``"all"``.
"""

from __future__ import annotations

import io
import warnings
from os import PathLike
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from sceneadapt.export.motion_input import as_joints, check_fps, check_suffix, output_errors
from sceneadapt.export.rig import CHILDREN, LEAVES, REST_DIRECTIONS, TOLERANCE, Rig, joint_translations, solve_rig
from sceneadapt.io import atomic_write

# T2M joint index -> BVH name (the SMPL-order template's names)
BVH_NAMES = (
    "Hips", "LeftUpLeg", "RightUpLeg", "Spine", "LeftLeg", "RightLeg", "Spine1", "LeftFoot", "RightFoot",
    "Spine2", "LeftToe", "RightToe", "Neck", "LeftShoulder", "RightShoulder", "Head", "LeftArm", "RightArm",
    "LeftForeArm", "RightForeArm", "LeftHand", "RightHand",
)
# End Site length past each leaf (metres): gives Blender's leaf bones a visible, sensible tail
_END_SITE = {10: 0.05, 11: 0.05, 15: 0.12, 20: 0.08, 21: 0.08}
_ROT_CHANNELS = "Zrotation Yrotation Xrotation"
_POS_CHANNELS = "Xposition Yposition Zposition"


def _order() -> list[int]:
    """Joints in BVH (depth-first) order. T2M child order is the template's: left leg, right leg,
    spine at the pelvis; neck, left arm, right arm at spine3."""
    out: list[int] = []

    def visit(j: int) -> None:
        out.append(j)
        for c in CHILDREN[j]:
            visit(c)

    visit(0)
    return out


BVH_ORDER = tuple(_order())


def _hierarchy(rig: Rig, translations: bool) -> str:
    lines = ["HIERARCHY"]
    depth = 0

    def visit(j: int) -> None:
        nonlocal depth
        ind = "\t" * depth
        off = rig.offsets[j]
        lines.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {BVH_NAMES[j]}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}\tOFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        pos = j == 0 or translations
        lines.append(f"{ind}\tCHANNELS {6 if pos else 3} {_POS_CHANNELS + ' ' if pos else ''}{_ROT_CHANNELS}")
        depth += 1
        if j in LEAVES:
            end = REST_DIRECTIONS[j] * _END_SITE[j]
            lines.extend([f"{ind}\tEnd Site", f"{ind}\t{{",
                          f"{ind}\t\tOFFSET {end[0]:.6f} {end[1]:.6f} {end[2]:.6f}", f"{ind}\t}}"])
        for c in CHILDREN[j]:
            visit(c)
        depth -= 1
        lines.append(f"{ind}}}")

    visit(0)
    return "\n".join(lines)


def bvh_channels(rig: Rig, translations: bool) -> np.ndarray:
    """(T, C) channel values in BVH order: root position + every joint's Z/Y/X Euler angles
    (degrees, intrinsic, unwrapped over time), plus the non-root positions when ``translations``."""
    order = list(BVH_ORDER)
    with warnings.catch_warnings():  # gimbal lock warning: the angles still compose exactly
        warnings.simplefilter("ignore", UserWarning)
        euler = Rotation.from_matrix(rig.local_rotations[:, order].reshape(-1, 3, 3)).as_euler("ZYX", degrees=True)
    euler = np.unwrap(euler.reshape(rig.num_frames, len(order), 3), period=360.0, axis=0)
    euler[:, [order.index(j) for j in LEAVES]] = 0.0  # leaves place nothing: identity
    cols = []
    for k, j in enumerate(order):
        if j == 0 or translations:
            cols.append(rig.local_translations[:, j])
        cols.append(euler[:, k])
    return np.concatenate(cols, axis=1)


def to_bvh(
    motion: object,
    path: str | PathLike,
    fps: float = 20.0,
    *,
    abs_root: bool = False,
    offsets: str = "fit",
    translations: str = "auto",
    tolerance: float = TOLERANCE,
) -> Path:
    """Write ``motion`` (joints (T, 22, 3) Y-up metres, or features (T, 263)) as a BVH file.

    ``offsets``: ``"fit"`` (rest bone lengths from the clip) or ``"target"`` (the T2M target
    skeleton); ``translations``: ``"auto"``, ``"root"`` or ``"all"`` (module docstring). The file
    appears only when complete (temporary name + rename). Returns ``path``.
    """
    path = check_suffix(path, (".bvh",))
    fps = check_fps(fps, path)
    rig = solve_rig(as_joints(motion, abs_root=abs_root, where=path), offsets=offsets, where=path)
    with_translations = joint_translations(rig, translations, tolerance, path)
    values = bvh_channels(rig, with_translations)
    buf = io.StringIO()
    buf.write(_hierarchy(rig, with_translations))
    buf.write(f"\nMOTION\nFrames: {rig.num_frames}\nFrame Time: {1.0 / fps:.8f}\n")
    np.savetxt(buf, values, fmt="%.6f", delimiter=" ")
    with output_errors(path), atomic_write(path, "w") as f:
        f.write(buf.getvalue())
    return path
