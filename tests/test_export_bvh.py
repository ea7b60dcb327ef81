"""to_bvh: round trips through the motion package's load_bvh within 1 mm (dataset clips, the sample
mocap files, generated-like non-rigid motion), parses with the independent `bvh` PyPI library in the
template's layout, re-imports as the SMPL family, and refuses bad input without leaving a file."""

from __future__ import annotations

from pathlib import Path

import bvh as bvh_lib
import numpy as np
import pytest
import torch

from sceneadapt.errors import InputError
from sceneadapt.export import to_bvh
from sceneadapt.export.bvh import BVH_NAMES
from sceneadapt.export.rig import solve_rig
from sceneadapt.motion import bvh_to_t2m, joints_from_features, load_bvh

MM = 1e-3


def _read_back(path) -> np.ndarray:
    joints, names, fps = load_bvh(path)
    assert fps == pytest.approx(20.0)
    return joints[:, [names.index(n) for n in BVH_NAMES]]


def _non_root_position_channels(path) -> int:
    with open(path) as f:
        tree = bvh_lib.Bvh(f.read())
    return sum("Xposition" in tree.joint_channels(n) for n in tree.get_joints_names()[1:])


@pytest.fixture(scope="module")
def clip(hml_sample) -> np.ndarray:
    return np.load(hml_sample / "new_joints" / "012314.npy")


def test_dataset_clip_round_trip_rotations_only(clip, tmp_path):
    path = to_bvh(clip, tmp_path / "clip.bvh")
    assert np.abs(_read_back(path) - clip).max() < MM
    # a rigid skeleton needs no per-joint positions: "auto" writes rotations only
    assert _non_root_position_channels(path) == 0


@pytest.mark.parametrize("name", ["cmu_jumping_jacks", "fair_wave_hello", "fair_jumping", "fair_dab"])
def test_sample_mocap_round_trip(bvh_dir, tmp_path, name):
    joints = bvh_to_t2m(bvh_dir / f"{name}.bvh")
    path = to_bvh(joints, tmp_path / f"{name}.bvh")
    assert np.linalg.norm(_read_back(path) - joints, axis=-1).max() < MM


def test_generated_like_motion_round_trip(hml_sample, tmp_path):
    """Features perturbed like a model's prediction: joints recovered from them are not rigid
    (bone lengths drift), so rotations alone miss them; "auto" adds per-joint positions."""
    feats = np.load(hml_sample / "new_joint_vecs" / "000612.npy")
    noisy = feats + np.random.default_rng(0).normal(0, 0.02, feats.shape).astype(np.float32)
    joints = joints_from_features(noisy).numpy()
    rig = solve_rig(joints)
    assert rig.rigid_error > 5 * MM  # the case the translation channels are for
    path = to_bvh(noisy, tmp_path / "gen.bvh")  # features input: recovered with the motion package
    assert _non_root_position_channels(path) == 21
    assert np.abs(_read_back(path) - joints).max() < MM
    # rotations only: the documented error, reproduced by the independent FK of load_bvh
    rot_only = _read_back(to_bvh(joints, tmp_path / "rot.bvh", translations="root"))
    assert np.linalg.norm(rot_only - joints, axis=-1).max() == pytest.approx(rig.rigid_error, rel=1e-3)


def test_abs_root_features_and_torch_input(hml_sample, tmp_path):
    from sceneadapt.motion import to_abs_root

    feats = np.load(hml_sample / "new_joint_vecs" / "000612.npy")
    expect = joints_from_features(feats).numpy()
    path = to_bvh(torch.from_numpy(to_abs_root(feats)), tmp_path / "abs.bvh", abs_root=True)
    assert np.abs(_read_back(path) - expect).max() < MM


def test_independent_parser_template_layout(clip, shared_data, tmp_path):
    path = to_bvh(clip, tmp_path / "clip.bvh", fps=20)
    with open(path) as f:
        ours = bvh_lib.Bvh(f.read())
    with open(shared_data / "bvh" / "smpl22_template.bvh") as f:
        template = bvh_lib.Bvh(f.read())
    assert ours.get_joints_names() == template.get_joints_names()  # same 22 names, same order
    assert ours.nframes == len(clip) and ours.frame_time == pytest.approx(0.05)
    for name in template.get_joints_names():
        assert ours.joint_channels(name) == template.joint_channels(name)
        assert ours.joint_parent_index(name) == template.joint_parent_index(name)
    root = np.array(ours.frames_joint_channels("Hips", ["Xposition", "Yposition", "Zposition"]), dtype=float)
    np.testing.assert_allclose(root, clip[:, 0], atol=1e-6)
    # the rest pose is a T-pose: arms along ±X, legs down
    assert ours.joint_offset("LeftForeArm")[0] > 0.2 and ours.joint_offset("RightForeArm")[0] < -0.2
    assert ours.joint_offset("LeftLeg")[1] < -0.3


def test_reimport_detects_smpl_metres(clip, tmp_path):
    from sceneadapt.motion.bvh import convert_bvh

    path = to_bvh(clip, tmp_path / "clip.bvh")
    joints, info = convert_bvh(path, 20.0, None, None)
    assert info.startswith("SMPL skeleton, +y up, unit m")
    lifted = clip - np.array([0.0, clip[..., 1].min(), 0.0])
    assert np.abs(joints - lifted).max() < MM


def test_target_offsets_share_one_skeleton(clip, hml_sample, tmp_path):
    other = joints_from_features(np.load(hml_sample / "new_joint_vecs" / "000612.npy")).numpy()
    a = solve_rig(clip, offsets="target").offsets
    b = solve_rig(other, offsets="target").offsets
    np.testing.assert_allclose(a, b)
    path = to_bvh(clip, tmp_path / "t.bvh", offsets="target", translations="all")
    assert np.abs(_read_back(path) - clip).max() < MM


def test_single_frame(clip, tmp_path):
    path = to_bvh(clip[:1], tmp_path / "one.bvh")
    assert np.abs(_read_back(path) - clip[:1]).max() < MM


def test_nan_features_refused(hml_sample, tmp_path):
    feats = np.load(hml_sample / "new_joint_vecs" / "000612.npy").copy()
    feats[3, 10] = np.nan
    with pytest.raises(InputError, match="NaN"):
        to_bvh(feats, tmp_path / "x.bvh")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("shape", [(10, 21, 3), (10, 22), (22, 3), (10, 22, 4)])
def test_wrong_shape_refused(tmp_path, shape):
    with pytest.raises(InputError, match=r"x\.bvh: .*\(T, 22, 3\)"):
        to_bvh(np.zeros(shape), tmp_path / "x.bvh")
    assert list(tmp_path.iterdir()) == []


def test_zero_length_bone_refused(clip, tmp_path):
    bad = clip.copy()
    bad[5, 4] = bad[5, 1]  # knee on the hip
    with pytest.raises(InputError, match="coincides with its parent at frame 5"):
        to_bvh(bad, tmp_path / "x.bvh")
    assert list(tmp_path.iterdir()) == []


def test_unwritable_output(clip, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(InputError, match="cannot create the output folder"):
        to_bvh(clip, blocker / "x.bvh")
    if Path("/proc/self").is_dir():  # Linux: a folder nobody can create files in, not even root
        with pytest.raises(InputError, match=r"^/proc/x\.bvh: cannot write"):
            to_bvh(clip, "/proc/x.bvh")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_bad_options(clip, tmp_path):
    with pytest.raises(InputError, match="unsupported file type '.txt'"):
        to_bvh(clip, tmp_path / "x.txt")
    with pytest.raises(InputError, match="translations must be"):
        to_bvh(clip, tmp_path / "x.bvh", translations="some")
    with pytest.raises(InputError, match="fps must be a positive number"):
        to_bvh(clip, tmp_path / "x.bvh", fps=0)
    assert list(tmp_path.iterdir()) == []
