"""Joint positions -> a rotation-driven 22-joint rig, shared by the BVH and glTF exporters.

A BVH or glTF joint carries one rotation that places *all* of its children, while the T2M IK
(:func:`sceneadapt.motion.inverse_kinematics`) solves one rotation per bone. So:

* **Single-child joints** (knees, ankles, spine1/2, neck, collars, shoulders, elbows): the joint's
  world rotation is its bone's world rotation from the motion package's IK. The IK's ``quats[:, 0]``
  is the facing rotation and chains hold rotations relative to their predecessor (the arm chains
  relative to the root), so the chain products are multiplied out into world rotations first
  (:func:`bone_world_rotations`). Each is then re-based from the T2M rest direction to the rig's
  T-pose rest direction (:data:`REST_DIRECTIONS`).
* **Branching joints** (pelvis: hips + spine1; spine3: neck + collars): the rotation that best maps
  the rest offsets of the children onto the observed child vectors (Kabsch, least squares), with
  the rest offsets fitted to the clip in an upright frame (hips/collars across +X, spine up +Y).
* **Leaves** (toes, head, wrists) copy their parent's rotation (they place nothing).

With these rotations a *rigid* skeleton (fixed bone lengths and a rigid pelvis / chest triangle,
as every clip that went through FK is) is reproduced exactly from the rest offsets alone.
Generated motion is not rigid (joints are predicted independently); ``local_translations`` holds
the exact per-frame parent-local offsets, which exporters write where the rest offsets fall
short (``rigid_error``).
"""

from __future__ import annotations

from dataclasses import dataclass
from os import PathLike

import numpy as np

from sceneadapt.errors import InputError
from sceneadapt.motion import T2M_SKELETON, check_joints, inverse_kinematics
from sceneadapt.motion.quaternion import IDENTITY, qbetween, qmul, quat_to_matrix

_SKEL = T2M_SKELETON
TOLERANCE = 1e-3  # metres: the exporters' round-trip promise
PARENTS = np.array(_SKEL.parents)
CHILDREN: tuple[tuple[int, ...], ...] = tuple(
    tuple(c for c in range(_SKEL.num_joints) if _SKEL.parents[c] == j) for j in range(_SKEL.num_joints)
)
BRANCHING = tuple(j for j, c in enumerate(CHILDREN) if len(c) > 1)  # (0, 9)
LEAVES = tuple(j for j, c in enumerate(CHILDREN) if not c)  # (10, 11, 15, 20, 21)

# Rest (bind) directions of each joint's bone from its parent: the T2M raw directions, except the
# arms point out sideways and the head up, so the rig's rest pose is a T-pose (what Blender,
# Mixamo and most retargeting tools expect).
REST_DIRECTIONS = _SKEL.raw_offsets.copy()
REST_DIRECTIONS[[16, 18, 20]] = (1.0, 0.0, 0.0)
REST_DIRECTIONS[[17, 19, 21]] = (-1.0, 0.0, 0.0)
REST_DIRECTIONS[15] = (0.0, 1.0, 0.0)
REST_DIRECTIONS.setflags(write=False)

# rotation from each rest direction to the T2M raw direction (the root row is unused)
_REBASE = np.concatenate([IDENTITY[None], qbetween(REST_DIRECTIONS[1:], _SKEL.raw_offsets[1:])])

# "across" (left minus right child) and "up" child of each branching joint, for its upright frame
_BRANCH_AXES = {0: (1, 2, 3), 9: (13, 14, 12)}


@dataclass
class Rig:
    """A posed 22-joint rig in T2M joint order (parents before children).

    Attributes:
        offsets: (22, 3) rest offset of each joint from its parent (pelvis: zeros), metres.
        root_positions: (T, 3) pelvis positions.
        world_rotations: (T, 22, 3, 3) each joint's frame in the world.
        local_rotations: (T, 22, 3, 3) relative to the parent's frame (pelvis: = world).
        local_translations: (T, 22, 3) exact offset from the parent in the parent's frame (pelvis:
            its position); equals ``offsets`` for a rigid skeleton.
        rigid_error: max joint distance (m) between the input and the rig driven by its rotations
            and rest ``offsets`` only.
    """

    offsets: np.ndarray
    root_positions: np.ndarray
    world_rotations: np.ndarray
    local_rotations: np.ndarray
    local_translations: np.ndarray
    rigid_error: float

    @property
    def num_frames(self) -> int:
        return self.root_positions.shape[0]


def bone_world_rotations(joints: np.ndarray) -> np.ndarray:
    """(T, 22, 3) -> (T, 22, 4) WXYZ: the IK's world rotation of each bone (parent -> joint),
    taking the T2M rest direction ``raw_offsets[j]`` onto the observed bone direction ([:, 0]: the
    facing rotation)."""
    quats = inverse_kinematics(joints, reference_hip_order=False)
    world = np.empty_like(quats)
    world[:, 0] = quats[:, 0]
    for chain in _SKEL.kinematic_chain:  # products along each chain, starting at the root rotation
        acc = quats[:, 0]
        for j in chain[1:]:
            acc = qmul(acc, quats[:, j])
            world[:, j] = acc
    return world


def _kabsch(rest: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """Best rotations R (T, 3, 3) with R @ rest[k] ≈ observed[:, k]; rest (K, 3), observed (T, K, 3)."""
    cov = np.einsum("tki,kj->tij", observed, rest)
    u, _, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.ones(u.shape[:-1])
    fix[:, -1] = d
    return (u * fix[:, None, :]) @ vt


def _upright_frames(vectors: np.ndarray, across: tuple[int, int], up: int) -> np.ndarray:
    """(T, 3, 3) orthonormal frames: X along vectors[:, a] - vectors[:, b], Y toward vectors[:, up]."""
    x = vectors[:, across[0]] - vectors[:, across[1]]
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = vectors[:, up] - (vectors[:, up] * x).sum(-1, keepdims=True) * x
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def solve_rig(
    joints: np.ndarray, offsets: str = "fit", where: str | PathLike | None = None
) -> Rig:
    """Fit the rig to (T, 22, 3) world joints (Y up, metres).

    ``offsets="fit"`` takes the rest bone lengths (median over the clip) and branching-joint
    shapes (mean in their upright frame) from the clip; ``"target"`` uses the T2M target
    skeleton's bone lengths for every bone (one skeleton for every clip, for retargeting).
    """
    if offsets not in ("fit", "target"):
        raise InputError(where, f"offsets must be 'fit' or 'target', got {offsets!r}")
    if np.asarray(joints).shape[:1] == (1,):  # one frame: IK needs no motion, the checks need two
        return _single(joints, offsets, where)
    pos = check_joints(joints, where).astype(np.float64)
    T, J = pos.shape[:2]
    vec = pos - pos[:, PARENTS.clip(0)]  # (T, 22, 3) bone vectors; [:, 0] is zero
    length = np.linalg.norm(vec, axis=-1)
    bone = quat_to_matrix(qmul(bone_world_rotations(pos), _REBASE))  # [:, j]: REST_DIRECTIONS[j] -> bone j
    if not np.isfinite(bone[:, 1:]).all():
        t = int(np.argwhere(~np.isfinite(bone[:, 1:]))[0, 0])
        raise InputError(where, f"the body's facing direction is undefined at frame {t} "
                                "(hip and shoulder lines cancel)")

    rest = np.zeros((J, 3))
    lengths = np.median(length, axis=0) if offsets == "fit" else _SKEL.target_bone_lengths
    rest[1:] = REST_DIRECTIONS[1:] * lengths[1:, None]
    world = np.empty((T, J, 3, 3))
    for j in range(J):
        kids = CHILDREN[j]
        if len(kids) == 1:
            world[:, j] = bone[:, kids[0]]
    for j in BRANCHING:
        a, b, up = _BRANCH_AXES[j]
        kids = list(CHILDREN[j])
        if offsets == "fit":
            frames = _upright_frames(vec, (a, b), up)
            local = np.einsum("tji,tkj->tki", frames, vec[:, kids])  # children in the upright frame
            rest[kids] = local.mean(0)
        world[:, j] = _kabsch(rest[kids], vec[:, kids])
    for j in LEAVES:
        world[:, j] = world[:, PARENTS[j]]

    parent_world = world[:, PARENTS.clip(0)]
    local_rot = np.einsum("tjik,tjil->tjkl", parent_world, world)  # R_parent^T R_joint
    local_rot[:, 0] = world[:, 0]
    local_t = np.einsum("tjik,tji->tjk", parent_world, vec)
    local_t[:, 0] = pos[:, 0]
    rebuilt = np.empty_like(pos)
    rebuilt[:, 0] = pos[:, 0]
    for j in range(1, J):  # parents come first in T2M order
        rebuilt[:, j] = rebuilt[:, PARENTS[j]] + world[:, PARENTS[j]] @ rest[j]
    error = float(np.linalg.norm(rebuilt - pos, axis=-1).max())
    return Rig(rest, pos[:, 0].copy(), world, local_rot, local_t, error)


def joint_translations(rig: Rig, mode: str, tolerance: float = TOLERANCE, where: str | PathLike | None = None) -> bool:
    """Whether an exporter writes per-joint translations: ``"all"`` yes, ``"root"`` no, ``"auto"``
    when the rotations and rest offsets alone miss the joints by more than ``tolerance`` metres."""
    if mode not in ("auto", "root", "all"):
        raise InputError(where, f"translations must be 'auto', 'root' or 'all', got {mode!r}")
    return mode == "all" or (mode == "auto" and rig.rigid_error > tolerance)


def _single(joints: np.ndarray, offsets: str, where: str | PathLike | None) -> Rig:
    """A one-frame clip: solve it as a two-frame still and keep the first frame."""
    arr = np.asarray(joints)
    rig = solve_rig(np.concatenate([arr, arr]), offsets, where)
    return Rig(rig.offsets, rig.root_positions[:1], rig.world_rotations[:1], rig.local_rotations[:1],
               rig.local_translations[:1], rig.rigid_error)
