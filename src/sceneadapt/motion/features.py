"""Joints <-> 263-d HumanML3D features, and the relative <-> global ("abs") root forms.

:func:`features_from_joints` is the reference ``process_file`` (docs/facts.md §1.3 step 3) and
:func:`joints_from_features` its ``recover_from_ric`` (§1.4), batched and differentiable in torch
for the training losses. :func:`to_abs_root` / :func:`to_rel_root` convert to and from CondMDI's
"abs_3d" root channels (§3.1) that the paper trains on.
"""

from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from typing import TypeVar

import numpy as np
import torch

from sceneadapt.errors import InputError
from sceneadapt.motion.kinematics import FORWARD, facing_direction, inverse_kinematics, retarget_scale, uniform_skeleton
from sceneadapt.motion.quaternion import qbetween, qfix, qinv, qmul, qrot, quat_to_cont6d
from sceneadapt.motion.skeleton import FEATURE_DIM, FEET_THRESHOLD, NUM_JOINTS, T2M_SKELETON

ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)
_SKEL = T2M_SKELETON


def check_joints(joints: object, where: str | PathLike | None = None) -> np.ndarray:
    """Validate global joints: a finite numeric (T, 22, 3) array with T >= 2 and no zero-length bone."""
    arr = joints.detach().cpu().numpy() if isinstance(joints, torch.Tensor) else np.asarray(joints)
    if arr.dtype.kind not in "fiu" or arr.ndim != 3 or arr.shape[1:] != (NUM_JOINTS, 3):
        raise InputError(where, f"joints must be a numeric (T, 22, 3) array, got {arr.dtype} {tuple(arr.shape)}")
    if arr.shape[0] < 2:
        raise InputError(where, f"joints need at least 2 frames to give features, got {arr.shape[0]}")
    if not np.isfinite(arr).all():
        raise InputError(where, f"joints contain {int((~np.isfinite(arr)).sum())} NaN/inf values")
    parents = list(_SKEL.parents[1:])
    bones = np.linalg.norm(arr[:, 1:] - arr[:, parents], axis=-1)
    if (bones < 1e-8).any():
        t, j = np.argwhere(bones < 1e-8)[0]
        raise InputError(where, f"joint {_SKEL.names[j + 1]} coincides with its parent at frame {t}")
    return arr


def check_features(features: object, where: str | PathLike | None = None, *, finite: bool = True) -> None:
    """Validate (..., T, 263) features: the width, and (for numpy input) no NaN/inf."""
    shape = tuple(features.shape) if hasattr(features, "shape") else np.shape(features)
    if len(shape) < 2 or shape[-1] != FEATURE_DIM:
        raise InputError(where, f"features must be (..., T, {FEATURE_DIM}), got {shape}")
    if finite and isinstance(features, np.ndarray) and not np.isfinite(features).all():
        raise InputError(where, f"features contain {int((~np.isfinite(features)).sum())} NaN/inf values")


@dataclass(frozen=True)
class CanonicalFrame:
    """The similarity transform :func:`canonical_joints` applies to a clip (the root exactly; the other
    joints exactly when the body has the T2M proportions up to a uniform scale):
    ``p_canon = scale · R_y(heading)ᵀ (p − (x0, 0, z0)) − (0, floor, 0)``, with (x0, z0) = ``origin_xz``,
    the world frame-0 pelvis. :func:`sceneadapt.scene.to_world` inverts it (its conventions)."""

    origin_xz: tuple[float, float]
    heading: float  # radians about +Y, 0 = facing +Z
    scale: float  # target / source lower-leg length (uniform_skeleton)
    floor: float  # canonical metres: the retargeted clip's lowest point, moved to y = 0


def _canonicalise(joints: np.ndarray, where: str | PathLike | None) -> tuple[np.ndarray, CanonicalFrame]:
    raw = check_joints(joints, where).astype(np.float64)
    pos = uniform_skeleton(raw)
    scale = retarget_scale(raw)
    floor = float(pos[..., 1].min())
    pos[..., 1] -= floor
    origin = pos[0, 0] * np.array([1.0, 0.0, 1.0])
    pos -= origin
    forward0 = facing_direction(pos[:1], _SKEL.face_joints, reference_hip_order=False)
    heading = float(np.arctan2(forward0[0, 0], forward0[0, 2]))
    frame = CanonicalFrame((float(raw[0, 0, 0]), float(raw[0, 0, 2])), heading, scale, floor)
    return qrot(qbetween(forward0, FORWARD)[None], pos), frame


def canonical_joints(joints: np.ndarray, *, where: str | PathLike | None = None) -> np.ndarray:
    """(T, 22, 3) global joints -> (T, 22, 3) float64 joints as the features see them.

    Steps 1-4 of the reference ``process_file`` (docs/facts.md §1.3): uniform skeleton (target
    bone lengths), lowest point at y = 0, frame-0 root x/z at the origin, frame 0 facing +Z
    (across vector with the correct hip order). ``joints_from_features(features_from_joints(j))``
    gives back ``canonical_joints(j)[:-1]``.
    """
    return _canonicalise(joints, where)[0]


def canonical_frame(joints: np.ndarray, *, where: str | PathLike | None = None) -> CanonicalFrame:
    """Where :func:`canonical_joints` puts a clip: the transform that registers its scene (docs/scene.md)."""
    return _canonicalise(joints, where)[1]


def features_from_joints(
    joints: np.ndarray, feet_threshold: float = FEET_THRESHOLD, *, where: str | PathLike | None = None
) -> np.ndarray:
    """(T, 22, 3) global joints (Y up, metres, 20 fps) -> (T-1, 263) float32 features.

    The reference pipeline: uniform skeleton to the target bone lengths; floor at y = 0;
    frame-0 root x/z at the origin; frame 0 facing +Z (correct hip order); foot contacts; IK with
    the smoothed forward direction and the reference's swapped hips (the root rotation
    ``r_rot``); then the layout of :data:`~sceneadapt.motion.skeleton.FEATURE_GROUPS`.
    ``where`` names the source in error messages.
    """
    pos = canonical_joints(joints, where=where)
    global_pos = pos

    # Foot contacts: squared per-frame displacement below the threshold (§1.3 step 5).
    def contacts(feet: tuple[int, int]) -> np.ndarray:
        step = global_pos[1:, list(feet)] - global_pos[:-1, list(feet)]
        return ((step**2).sum(-1) < feet_threshold).astype(np.float64)

    feet = np.concatenate([contacts(_SKEL.feet_left), contacts(_SKEL.feet_right)], axis=-1)

    quats = qfix(inverse_kinematics(pos, _SKEL.face_joints, smooth_forward=True))
    r_rot = quats[:, 0]
    root_vel = qrot(r_rot[1:], pos[1:, 0] - pos[:-1, 0])[:, [0, 2]]
    rot_vel = np.arcsin(np.clip(qmul(r_rot[1:], qinv(r_rot[:-1]))[:, 2], -1.0, 1.0))

    ric = pos - pos[:, :1] * np.array([1.0, 0.0, 1.0])
    ric = qrot(r_rot[:, None], ric)
    local_vel = qrot(r_rot[:-1, None], pos[1:] - pos[:-1])
    rot6d = quat_to_cont6d(quats[:, 1:])

    n = len(pos) - 1
    out = np.concatenate(
        [
            rot_vel[:, None], root_vel, ric[:-1, 0, 1:2],
            ric[:-1, 1:].reshape(n, -1), rot6d[:-1].reshape(n, -1), local_vel.reshape(n, -1), feet,
        ],
        axis=-1,
    )
    if not np.isfinite(out).all():
        t = int(np.argwhere(~np.isfinite(out))[0, 0])
        raise InputError(where, f"the body's facing direction is undefined near frame {t} "
                                "(hip and shoulder lines cancel or are vertical)")
    return out.astype(np.float32)


def _to_tensor(x: object) -> tuple[torch.Tensor, bool]:
    if isinstance(x, torch.Tensor):
        return (x if x.is_floating_point() else x.float()), False
    arr = np.asarray(x)
    return torch.from_numpy(arr if arr.dtype.kind == "f" else arr.astype(np.float32)), True


def _root_from_features(data: torch.Tensor, abs_root: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(..., T, 263) -> root half-angle (..., T) and global root x, z (..., T) (§1.4, §3.1)."""
    if abs_root:
        return data[..., 0], data[..., 1], data[..., 2]
    # ang[0] = 0, ang[t] = sum_{k<t} rot_vel[k]
    ang = torch.cumsum(torch.nn.functional.pad(data[..., :-1, 0], (1, 0)), dim=-1)
    vx = torch.nn.functional.pad(data[..., :-1, 1], (1, 0))
    vz = torch.nn.functional.pad(data[..., :-1, 2], (1, 0))
    cos, sin = torch.cos(2 * ang), torch.sin(2 * ang)
    # rotate each velocity by the inverse of (cos ang, 0, sin ang, 0), a turn of -2·ang about Y
    x = torch.cumsum(cos * vx - sin * vz, dim=-1)
    z = torch.cumsum(sin * vx + cos * vz, dim=-1)
    return ang, x, z


def joints_from_features(features: np.ndarray | torch.Tensor, abs_root: bool = False) -> torch.Tensor:
    """(..., T, 263) features -> (..., T, 22, 3) global joints (the reference ``recover_from_ric``).

    Batched over any leading dims, differentiable, on the input's device and dtype (numpy input
    becomes a CPU tensor). ``abs_root`` reads channels 0-2 as the global root angle and x/z
    (:func:`to_abs_root`). Numpy input is checked for NaN/inf; tensors only for their width (a
    finiteness check would synchronise the GPU inside training losses).
    """
    check_features(features)
    data, _ = _to_tensor(features)
    ang, root_x, root_z = _root_from_features(data, abs_root)
    # ric rotated by the inverse of (cos ang, 0, sin ang, 0), a turn of -2·ang about Y, as one
    # small matmul on row vectors: [x, y, z] @ [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    cos, sin = torch.cos(2 * ang), torch.sin(2 * ang)
    zero, one = torch.zeros_like(cos), torch.ones_like(cos)
    turn = torch.stack([cos, zero, sin, zero, one, zero, -sin, zero, cos], dim=-1).unflatten(-1, (3, 3))
    ric = data[..., 4:67].unflatten(-1, (NUM_JOINTS - 1, 3))
    root = torch.stack([root_x, data[..., 3], root_z], dim=-1)
    body = ric @ turn + torch.stack([root_x, zero, root_z], dim=-1)[..., None, :]
    return torch.cat([root[..., None, :], body], dim=-2)


def to_abs_root(features: ArrayT) -> ArrayT:
    """(..., T, 263) relative features -> CondMDI "abs_3d" features (docs/facts.md §3.1).

    Channel 0 becomes the integrated root half-angle (rad), channels 1-2 the global root x/z (m) in
    the canonical frame; channels 3: are unchanged. Same type (numpy/torch) and dtype out.
    """
    check_features(features)
    data, was_numpy = _to_tensor(features)
    ang, x, z = _root_from_features(data, abs_root=False)
    out = torch.cat([ang[..., None], x[..., None], z[..., None], data[..., 3:]], dim=-1)
    return out.numpy() if was_numpy else out


def to_rel_root(features: ArrayT) -> ArrayT:
    """Inverse of :func:`to_abs_root`: (..., T, 263) abs-root features -> relative features.

    Frame t's rotation and linear velocities need frame t+1, which the last frame lacks: the
    last frame repeats the second-to-last frame's root velocities (constant-velocity
    extrapolation, as CondMDI duplicates the last frame after re-extraction); with T = 1 they are 0.
    """
    check_features(features)
    data, was_numpy = _to_tensor(features)
    ang, x, z = data[..., 0], data[..., 1], data[..., 2]
    d_ang = ang[..., 1:] - ang[..., :-1]
    dx, dz = x[..., 1:] - x[..., :-1], z[..., 1:] - z[..., :-1]
    # rotate the step into frame t+1's facing frame: a turn of +2·ang[t+1] about Y
    cos, sin = torch.cos(2 * ang[..., 1:]), torch.sin(2 * ang[..., 1:])
    vx, vz = cos * dx + sin * dz, -sin * dx + cos * dz
    root = torch.stack([d_ang, vx, vz], dim=-1)
    last = root[..., -1:, :] if root.shape[-2] > 0 else torch.zeros_like(data[..., :1, :3])
    root = torch.cat([root, last], dim=-2)
    out = torch.cat([root, data[..., 3:]], dim=-1)
    return out.numpy() if was_numpy else out


def mirror(joints: ArrayT) -> ArrayT:
    """(..., 22, 3) joints -> their mirror image: x negated, left and right joints swapped (§1.3 step 2)."""
    shape = tuple(joints.shape)
    if len(shape) < 2 or shape[-2:] != (NUM_JOINTS, 3):
        raise InputError(None, f"joints must be (..., 22, 3), got {shape}")
    perm = _SKEL.mirror_permutation
    if isinstance(joints, torch.Tensor):
        out = joints[..., torch.as_tensor(perm, device=joints.device), :].clone()
    else:
        out = np.asarray(joints)[..., perm, :].copy()
    out[..., 0] = -out[..., 0]
    return out
