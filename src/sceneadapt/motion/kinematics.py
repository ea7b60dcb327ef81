"""Inverse and forward kinematics of the T2M skeleton (docs/facts.md §1.2, §1.3 step 3.1).

One IK for everything that needs joint rotations from positions: the 263-d features (with
``smooth_forward=True``), the uniform-skeleton retargeting, and the BVH exporter.

Convention (the reference ``common/skeleton.py``): ``quats[:, 0]`` is the root (facing)
rotation; for a chain ``c0 -> c1 -> ... -> cn`` the FK world rotation of bone ``c(i-1) -> c(i)``
is ``quats[:, 0] * quats[:, c1] * ... * quats[:, ci]`` and it carries ``offsets[ci]`` onto that
bone. Chains that start at joint 9 (the arms) therefore hold rotations relative to the root,
not to the spine.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from sceneadapt.motion.quaternion import IDENTITY, qbetween, qinv, qmul, qrot
from sceneadapt.motion.skeleton import LEG_SCALE_JOINTS, T2M_SKELETON, Skeleton

UP = np.array([0.0, 1.0, 0.0])
FORWARD = np.array([0.0, 0.0, 1.0])
FORWARD_SMOOTHING_SIGMA = 20  # frames (docs/facts.md §1.1)


def facing_direction(
    joints: np.ndarray, face_joint_idx: tuple[int, int, int, int], reference_hip_order: bool
) -> np.ndarray:
    """(T, J, 3) -> (T, 3) horizontal forward direction of the body, *not* normalised.

    ``face_joint_idx = (r_hip, l_hip, r_shoulder, l_shoulder)``. The across vector is
    ``(r_hip - l_hip) + (r_shoulder - l_shoulder)`` and forward = up × across. With
    ``reference_hip_order`` the hips are swapped exactly as the reference IK unpacks them
    (docs/facts.md §1.2 "Known bug"): across = ``(l_hip - r_hip) + (r_shoulder - l_shoulder)``.
    """
    r_hip, l_hip, r_sdr, l_sdr = face_joint_idx
    if reference_hip_order:
        r_hip, l_hip = l_hip, r_hip
    across = (joints[:, r_hip] - joints[:, l_hip]) + (joints[:, r_sdr] - joints[:, l_sdr])
    across = across / np.linalg.norm(across, axis=-1, keepdims=True)
    # Its length is the horizontal part of the unit across vector; the reference smooths these
    # unnormalised vectors, so a tilted frame weighs less in the smoothed forward.
    return np.cross(UP, across)


def inverse_kinematics(
    joints: np.ndarray,
    face_joint_idx: tuple[int, int, int, int] = T2M_SKELETON.face_joints,
    smooth_forward: bool = False,
    *,
    reference_hip_order: bool = True,
    skeleton: Skeleton = T2M_SKELETON,
) -> np.ndarray:
    """Global joint positions (T, J, 3) -> local rotations (T, J, 4) WXYZ, float64.

    ``quats[:, 0]`` turns the body's forward direction onto +Z (Gaussian-smoothed over time,
    σ = 20 frames, when ``smooth_forward``) and is the identity on frame 0, as in the reference.
    Each bone's rotation is the shortest arc from its rest direction (``skeleton.raw_offsets``)
    to the observed bone direction, expressed relative to its chain predecessor, so that
    :func:`forward_kinematics` reproduces the bone directions exactly.
    """
    joints = np.asarray(joints, dtype=np.float64)
    forward = facing_direction(joints, face_joint_idx, reference_hip_order)
    if smooth_forward:
        forward = gaussian_filter1d(forward, FORWARD_SMOOTHING_SIGMA, axis=0, mode="nearest")
    forward = forward / np.linalg.norm(forward, axis=-1, keepdims=True)
    root_quat = qbetween(forward, FORWARD)
    root_quat[0] = IDENTITY  # the reference forces frame 0 to the identity

    # All bones at once: each bone's world rotation is the shortest arc from its rest direction;
    # its local rotation is relative to the previous bone of its chain (the root rotation for a
    # chain's first bone), so the FK products telescope back to the world rotations.
    child, parent, prev = _chain_links(skeleton)
    bone = joints[:, child] - joints[:, parent]
    bone = bone / np.linalg.norm(bone, axis=-1, keepdims=True)
    world = qbetween(np.broadcast_to(skeleton.raw_offsets[child], bone.shape), bone)  # (T, B, 4)
    world_prev = np.concatenate([root_quat[:, None], world], axis=1)[:, prev + 1]
    quats = np.zeros(joints.shape[:-1] + (4,))
    quats[:, 0] = root_quat
    quats[:, child] = qmul(qinv(world_prev), world)
    return quats


def _chain_links(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per bone (in chain order): child joint, parent joint, and the index of the previous bone
    of its chain (-1 for a chain's first bone)."""
    child, parent, prev = [], [], []
    for chain in skeleton.kinematic_chain:
        for k in range(1, len(chain)):
            child.append(chain[k])
            parent.append(chain[k - 1])
            prev.append(len(child) - 2 if k > 1 else -1)
    return np.array(child), np.array(parent), np.array(prev)


def forward_kinematics(
    quats: np.ndarray, root_pos: np.ndarray, offsets: np.ndarray, *, skeleton: Skeleton = T2M_SKELETON
) -> np.ndarray:
    """Local rotations (T, J, 4) WXYZ, root positions (T, 3), offsets (J, 3) or (T, J, 3) -> (T, J, 3).

    The inverse of :func:`inverse_kinematics` for positions: with the offsets of the skeleton
    the joints came from, it returns them (bone lengths are whatever ``offsets`` say).
    """
    quats = np.asarray(quats, dtype=np.float64)
    offsets = np.broadcast_to(np.asarray(offsets, dtype=np.float64), quats.shape[:-1] + (3,))
    joints = np.zeros(quats.shape[:-1] + (3,))
    joints[:, 0] = root_pos
    # all bones of one tree depth per step (7 steps for T2M): a bone needs its parent joint and
    # its chain's previous bone, both shallower
    child, parent, prev = _chain_links(skeleton)
    level = np.zeros(skeleton.num_joints, dtype=int)
    for j in range(1, skeleton.num_joints):
        level[j] = level[skeleton.parents[j]] + 1
    world = np.zeros(quats.shape[:1] + (len(child), 4))
    for d in range(1, level.max() + 1):
        bones = np.flatnonzero(level[child] == d)
        first = prev[bones] < 0
        before = np.where(first[None, :, None], quats[:, :1], world[:, np.maximum(prev[bones], 0)])
        world[:, bones] = qmul(before, quats[:, child[bones]])
        joints[:, child[bones]] = qrot(world[:, bones], offsets[:, child[bones]]) + joints[:, parent[bones]]
    return joints


def bone_offsets(joints_frame: np.ndarray, skeleton: Skeleton = T2M_SKELETON) -> np.ndarray:
    """(J, 3) one frame of joints -> (J, 3) offsets = raw direction × that frame's bone length."""
    parents = np.array(skeleton.parents[1:])
    lengths = np.linalg.norm(joints_frame[1:] - joints_frame[parents], axis=-1)
    offsets = np.zeros_like(skeleton.raw_offsets)
    offsets[1:] = skeleton.raw_offsets[1:] * lengths[:, None]
    return offsets


def uniform_skeleton(joints: np.ndarray, skeleton: Skeleton = T2M_SKELETON) -> np.ndarray:
    """Retarget (T, J, 3) joints to the target bone lengths (reference ``uniform_skeleton``).

    Root positions scale by target/source lower-leg length (frame 0's offsets of joints 5 and 8);
    bones keep their directions and take the target lengths.
    """
    quats = inverse_kinematics(joints, skeleton.face_joints, skeleton=skeleton)
    return forward_kinematics(quats, joints[:, 0] * retarget_scale(joints, skeleton), skeleton.target_offsets, skeleton=skeleton)


def retarget_scale(joints: np.ndarray, skeleton: Skeleton = T2M_SKELETON) -> float:
    """The factor :func:`uniform_skeleton` scales root positions by: target / source lower-leg length
    (frame 0's offsets of joints 5 and 8)."""
    src = bone_offsets(joints[0], skeleton)
    leg = list(LEG_SCALE_JOINTS)
    return float(np.abs(skeleton.target_offsets[leg]).max(-1).sum() / np.abs(src[leg]).max(-1).sum())
