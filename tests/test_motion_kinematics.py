"""Quaternion maths against scipy (an independent XYZW implementation) and IK/FK round trips."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sceneadapt.motion import T2M_SKELETON, forward_kinematics, inverse_kinematics, uniform_skeleton
from sceneadapt.motion.kinematics import bone_offsets
from sceneadapt.motion.quaternion import from_xyzw, qbetween, qfix, qinv, qmul, qrot, quat_to_cont6d, quat_to_matrix, to_xyzw

RNG = np.random.default_rng(0)


def random_quats(n: int) -> np.ndarray:
    return from_xyzw(Rotation.random(n, random_state=1).as_quat())


def test_against_scipy():
    a, b = random_quats(50), random_quats(50)[::-1]
    ra, rb = Rotation.from_quat(to_xyzw(a)), Rotation.from_quat(to_xyzw(b))
    v = RNG.normal(size=(50, 3))
    np.testing.assert_allclose(qrot(a, v), ra.apply(v), atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(a), ra.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(qrot(qmul(a, b), v), (ra * rb).apply(v), atol=1e-12)
    np.testing.assert_allclose(qrot(qmul(a, qinv(a)), v), v, atol=1e-12)
    m = ra.as_matrix()
    np.testing.assert_allclose(quat_to_cont6d(a), np.concatenate([m[:, :, 0], m[:, :, 1]], -1), atol=1e-12)


def test_qbetween():
    u, v = RNG.normal(size=(100, 3)), RNG.normal(size=(100, 3))
    q = qbetween(u, v)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0)
    rotated = qrot(q, u / np.linalg.norm(u, axis=-1, keepdims=True))
    np.testing.assert_allclose(rotated, v / np.linalg.norm(v, axis=-1, keepdims=True), atol=1e-12)
    # shortest arc: the rotation axis is perpendicular to both
    np.testing.assert_allclose((q[:, 1:] * u).sum(-1), 0.0, atol=1e-12)
    # opposite directions: a half turn, no NaN
    w = np.array([[0.0, -1.0, 0.0], [1.0, 2.0, 3.0]])
    q = qbetween(w, -w)
    assert np.isfinite(q).all()
    np.testing.assert_allclose(qrot(q, w), -w, atol=1e-12)


def test_qfix_keeps_rotations_and_makes_them_continuous():
    q = random_quats(40)[:, None]
    q = np.repeat(q, 2, axis=1)
    fixed = qfix(q)
    assert ((fixed[1:] * fixed[:-1]).sum(-1) >= 0).all()
    np.testing.assert_allclose(np.abs((fixed * q).sum(-1)), 1.0)


def fk_random_pose(T: int = 8) -> tuple[np.ndarray, np.ndarray]:
    quats = from_xyzw(Rotation.random(T * 22, random_state=3).as_quat()).reshape(T, 22, 4)
    root = RNG.normal(size=(T, 3))
    return forward_kinematics(quats, root, T2M_SKELETON.target_offsets), root


@pytest.mark.parametrize("smooth", [False, True])
@pytest.mark.parametrize("hips", [False, True])
def test_ik_fk_round_trip(smooth, hips):
    joints, root = fk_random_pose()
    quats = inverse_kinematics(joints, smooth_forward=smooth, reference_hip_order=hips)
    assert quats.shape == (8, 22, 4)
    np.testing.assert_allclose(quats[0, 0], [1, 0, 0, 0])  # frame-0 root rotation is the identity
    back = forward_kinematics(quats, root, bone_offsets(joints[0]))
    np.testing.assert_allclose(back, joints, atol=1e-10)


def test_root_rotation_faces_forward():
    joints, _ = fk_random_pose(5)
    quats = inverse_kinematics(joints, reference_hip_order=False)
    r_hip, l_hip, r_sdr, l_sdr = T2M_SKELETON.face_joints
    across = joints[:, r_hip] - joints[:, l_hip] + joints[:, r_sdr] - joints[:, l_sdr]
    forward = np.cross([0.0, 1.0, 0.0], across)
    faced = qrot(quats[1:, 0], forward[1:])
    np.testing.assert_allclose(faced[:, [0, 1]], 0.0, atol=1e-10)
    assert (faced[:, 2] > 0).all()


def test_uniform_skeleton_gives_target_lengths_and_keeps_directions():
    joints, _ = fk_random_pose()
    stretched = joints * 1.7
    out = uniform_skeleton(stretched)
    parents = list(T2M_SKELETON.parents[1:])
    lengths = np.linalg.norm(out[:, 1:] - out[:, parents], axis=-1)
    target = np.broadcast_to(T2M_SKELETON.target_bone_lengths[1:], lengths.shape)
    np.testing.assert_allclose(lengths, target, atol=1e-10)
    d_in = stretched[:, 1:] - stretched[:, parents]
    d_out = out[:, 1:] - out[:, parents]
    cos = (d_in * d_out).sum(-1) / np.linalg.norm(d_in, axis=-1) / np.linalg.norm(d_out, axis=-1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-10)
    np.testing.assert_allclose(out[:, 0], joints[:, 0], atol=1e-10)  # root scaled back by the leg ratio
