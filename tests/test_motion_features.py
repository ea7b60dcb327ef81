"""Joints <-> 263-d features against the released HumanML3D sample (docs/facts.md §1, §3.1)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sceneadapt.errors import InputError
from sceneadapt.motion import FEATURE_GROUPS, T2M_SKELETON, canonical_joints, features_from_joints, joints_from_features, mirror, to_abs_root, to_rel_root
from sceneadapt.motion import features as features_mod
from sceneadapt.motion.kinematics import inverse_kinematics
from sceneadapt.motion.quaternion import qbetween, qrot

CLIPS = ("012314", "000612")


@pytest.fixture(scope="module")
def released(hml_sample):
    feats = {c: np.load(hml_sample / "new_joint_vecs" / f"{c}.npy") for c in CLIPS}
    joints = np.load(hml_sample / "new_joints" / "012314.npy")
    return feats, joints


@pytest.fixture(scope="module")
def extracted(released):
    _, joints = released
    return features_from_joints(joints)


def test_recovery_matches_released_joints(released):
    feats, joints = released
    rec = joints_from_features(feats["012314"])
    assert isinstance(rec, torch.Tensor) and rec.dtype == torch.float32
    assert rec.shape == (170, 22, 3)
    assert np.abs(rec.numpy() - joints).max() <= 1e-5


def test_features_match_released_group_by_group(released, extracted):
    feats, _ = released
    ref = feats["012314"][:169]
    assert extracted.shape == (169, 263) and extracted.dtype == np.float32
    tol = {"root_rot": 1e-3, "root_vel": 1e-3, "root_y": 1e-3, "ric": 1e-2, "rot": 2e-2, "local_vel": 1e-3,
           "contacts": 0.0}
    for name, group in FEATURE_GROUPS.items():
        err = np.abs(extracted[:, group] - ref[:, group]).max()
        assert err <= tol[name], f"{name}: max error {err}"


def test_extracted_features_recover_the_input(released, extracted):
    _, joints = released
    rec = joints_from_features(extracted).numpy()
    assert np.abs(rec - joints[:169]).max() <= 1e-3
    # exactly (to float32) what the pipeline canonicalised
    assert np.abs(rec - canonical_joints(joints)[:169]).max() <= 1e-5


def test_deterministic(released, extracted):
    _, joints = released
    np.testing.assert_array_equal(features_from_joints(joints), extracted)


def test_reference_hip_order_is_what_matches_the_release(released, monkeypatch):
    """Without the reference's swapped hips in the IK (§1.2 "Known bug") the release is not matched."""
    feats, joints = released

    def ik_correct_hips(*args, **kwargs):
        return inverse_kinematics(*args, **kwargs, reference_hip_order=False)

    monkeypatch.setattr(features_mod, "inverse_kinematics", ik_correct_hips)
    wrong = features_from_joints(joints)
    assert np.abs(wrong[:, 0] - feats["012314"][:169, 0]).max() > 1e-2


def test_canonicalisation_invariances(released, extracted):
    """Translation, turning about Y and uniform scale of the input do not change the features."""
    _, joints = released
    angle = 0.7
    turn = qbetween(np.array([0.0, 0.0, 1.0]), np.array([np.sin(angle), 0.0, np.cos(angle)]))
    moved = qrot(turn[None, None], joints.astype(np.float64)) * 1.3 + np.array([2.0, 0.5, -1.0])
    np.testing.assert_allclose(features_from_joints(moved), extracted, atol=2e-4)


def test_output_is_canonical(released):
    _, joints = released
    shifted = joints + np.array([1.0, 0.3, 2.0], dtype=np.float32)
    rec = joints_from_features(features_from_joints(shifted)).numpy()
    assert abs(rec[..., 1].min()) < 1e-3  # on the floor (of the first T-1 frames)
    np.testing.assert_allclose(rec[0, 0, [0, 2]], 0.0, atol=1e-6)  # frame-0 root at the origin
    across = (rec[0, 2] - rec[0, 1]) + (rec[0, 17] - rec[0, 16])
    forward = np.cross([0.0, 1.0, 0.0], across)
    assert forward[2] / np.linalg.norm(forward) > 0.999  # faces +Z


@pytest.mark.parametrize("clip", CLIPS)
def test_abs_rel_round_trip(released, clip):
    f = released[0][clip]
    absf = to_abs_root(f)
    assert isinstance(absf, np.ndarray) and absf.dtype == f.dtype
    back = to_rel_root(absf)
    np.testing.assert_allclose(back[:-1], f[:-1], atol=1e-5)
    np.testing.assert_array_equal(back[-1, :3], back[-2, :3])  # documented last-frame fill
    np.testing.assert_array_equal(back[:, 3:], f[:, 3:])
    j_abs = joints_from_features(absf, abs_root=True)
    j_rel = joints_from_features(f)
    assert (j_abs - j_rel).abs().max() <= 1e-5
    # abs form: channel 0 the integrated angle, channels 1-2 the global root x/z
    np.testing.assert_allclose(absf[:, [1, 2]], j_rel[:, 0, [0, 2]].numpy(), atol=1e-6)
    assert absf[0, 0] == 0.0


def test_abs_rel_torch_batched(released):
    f = torch.from_numpy(np.stack([released[0]["012314"][:160], released[0]["000612"][:160]])).double()
    absf = to_abs_root(f)
    assert isinstance(absf, torch.Tensor) and absf.dtype == torch.float64
    assert (to_rel_root(absf)[:, :-1] - f[:, :-1]).abs().max() < 1e-9


def test_batched_recovery_equals_per_clip_and_is_differentiable(released):
    feats = released[0]
    clips = [feats[c][:150].astype(np.float32) for c in CLIPS]
    out = joints_from_features(torch.from_numpy(np.stack(clips)))
    assert out.shape == (2, 150, 22, 3)
    for i, clip in enumerate(clips):
        assert torch.allclose(out[i], joints_from_features(clip), atol=1e-6, rtol=0)
    batch = torch.from_numpy(np.stack(clips))
    small = batch[:, :12].double().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: joints_from_features(x), (small,), eps=1e-6, atol=1e-5, fast_mode=True)
    small_abs = to_abs_root(small.detach()).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: joints_from_features(x, abs_root=True), (small_abs,), fast_mode=True)


def test_recovery_of_a_hand_built_clip():
    """Independent of the release: a root turning at a constant rate and moving forward."""
    T, rate, speed = 30, 0.05, 0.04
    f = np.zeros((T, 263), dtype=np.float64)
    f[:, 0], f[:, 2], f[:, 3] = rate, speed, 0.9
    f[:, 4:7] = [0.1, 0.8, 0.0]  # joint 1 offset from the root in the facing frame
    j = joints_from_features(f).numpy()
    heading = 2 * rate * np.arange(T)  # body turn angle (twice the half-angle)
    step = j[1:, 0] - j[:-1, 0]
    # each step is along the next frame's forward direction, rotated back to the world
    expect = speed * np.stack([np.sin(-heading[1:]), np.zeros(T - 1), np.cos(-heading[1:])], -1)
    np.testing.assert_allclose(step, expect, atol=1e-12)
    rel = j[:, 1] - j[:, 0]
    np.testing.assert_allclose(rel[:, 0], 0.1 * np.cos(heading), atol=1e-12)
    np.testing.assert_allclose(rel[:, 2], 0.1 * np.sin(heading), atol=1e-12)


def test_contacts_follow_foot_speed(released):
    _, joints = released
    still = np.repeat(joints[:1], 10, axis=0)
    f = features_from_joints(still)
    np.testing.assert_array_equal(f[:, FEATURE_GROUPS["contacts"]], 1.0)
    # swing the left leg about its hip, 0.1 rad/frame: the ankle (~0.8 m away) moves ~8 cm/frame
    moving = still.astype(np.float64)
    for t in range(10):
        a = 0.1 * t
        turn = np.array([np.cos(a / 2), np.sin(a / 2), 0.0, 0.0])  # about X
        moving[t, [4, 7, 10]] = qrot(turn[None], moving[t, [4, 7, 10]] - moving[t, 1]) + moving[t, 1]
    f = features_from_joints(moving)
    np.testing.assert_array_equal(f[:, 259:261], 0.0)
    np.testing.assert_array_equal(f[:, 261:263], 1.0)


def test_mirror(released):
    _, joints = released
    m = mirror(joints)
    np.testing.assert_array_equal(mirror(m), joints)
    np.testing.assert_array_equal(m[:, 1, 0], -joints[:, 2, 0])
    np.testing.assert_array_equal(m[:, 0], joints[:, 0] * np.array([-1, 1, 1], dtype=np.float32))
    mt = mirror(torch.from_numpy(joints))
    np.testing.assert_array_equal(mt.numpy(), m)
    # the mirrored clip turns the other way by the same total angle
    total, total_m = features_from_joints(joints)[:, 0].sum(), features_from_joints(m)[:, 0].sum()
    assert abs(total) > 0.3 and abs(total_m + total) < 0.05 * abs(total)


def test_skeleton_constants():
    s = T2M_SKELETON
    assert s.num_joints == 22 and len(s.parents) == 22 and s.parents[0] == -1
    for chain in s.kinematic_chain:
        for parent, child in zip(chain[:-1], chain[1:]):
            assert s.parents[child] == parent
    np.testing.assert_allclose(np.linalg.norm(s.target_offsets, axis=-1), s.target_bone_lengths)
    assert s.names[s.mirror_permutation[s.index("left_wrist")]] == "right_wrist"
    assert sum(g.stop - g.start for g in FEATURE_GROUPS.values()) == 263


@pytest.mark.parametrize(
    "bad, fault",
    [
        (np.zeros((10, 21, 3)), "(T, 22, 3)"),
        (np.zeros((10, 22)), "(T, 22, 3)"),
        (np.zeros((1, 22, 3)), "at least 2 frames"),
        (np.full((5, 22, 3), np.nan), "NaN"),
        (np.array([["a"] * 3] * 22)[None].repeat(3, 0), "numeric"),
    ],
)
def test_bad_joints(bad, fault):
    with pytest.raises(InputError, match=fault.replace("(", r"\(").replace(")", r"\)")) as e:
        features_from_joints(bad, where="clip.npy")
    assert str(e.value).startswith("clip.npy: ") and "\n" not in str(e.value)


def test_bad_joints_zero_bone(released):
    j = released[1][:5].copy()
    j[2, 4] = j[2, 1]
    with pytest.raises(InputError, match="left_knee coincides with its parent at frame 2"):
        features_from_joints(j)


@pytest.mark.parametrize("fn", [joints_from_features, to_abs_root, to_rel_root])
def test_bad_features(fn):
    with pytest.raises(InputError, match=r"\(\.\.\., T, 263\), got \(10, 262\)"):
        fn(np.zeros((10, 262), dtype=np.float32))
    bad = np.zeros((10, 263), dtype=np.float32)
    bad[3, 7] = np.inf
    with pytest.raises(InputError, match="1 NaN/inf"):
        fn(bad)


def test_degenerate_facing_is_refused(released, monkeypatch):
    """A pose whose across vector has no horizontal part gives no facing: an error, not NaN features."""
    import sceneadapt.motion.kinematics as kinematics

    monkeypatch.setattr(kinematics, "facing_direction", lambda joints, *a, **k: np.zeros((len(joints), 3)))
    with pytest.raises(InputError, match="flat.npy: the body's facing direction is undefined near frame 0"):
        with np.errstate(invalid="ignore"):
            features_from_joints(released[1][:6], where="flat.npy")
