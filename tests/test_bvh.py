"""BVH import: parser (cross-checked with the `bvh` package), FK, skeleton maps, units, up axis,
resampling, the five sample files, the import-bvh CLI and its bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

from sceneadapt.commands import main
from sceneadapt.errors import InputError
from sceneadapt.motion import FEATURE_GROUPS, T2M_SKELETON, canonical_joints, features_from_joints, joints_from_features
from sceneadapt.motion.bvh import bvh_to_t2m, load_bvh, read_bvh, resample

FILES = ("cmu_jumping_jacks", "fair_dab", "fair_jumping", "fair_wave_hello", "smpl22_template")

TINY = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Arm
  {
    OFFSET 10 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.05
1 2 3 0 0 0 0 0 0
0 0 0 90 0 0 0 90 0
"""


def test_tiny_bvh_forward_kinematics(tmp_path):
    path = tmp_path / "tiny.bvh"
    path.write_text(TINY)
    joints, names, fps = load_bvh(path)
    assert names == ["Hips", "Arm"] and fps == pytest.approx(20.0)
    np.testing.assert_allclose(joints[0], [[1, 2, 3], [11, 2, 3]], atol=1e-12)
    # frame 1: the root turns 90° about Z, so the arm's +X offset points along +Y
    np.testing.assert_allclose(joints[1], [[0, 0, 0], [0, 10, 0]], atol=1e-12)


def test_rotation_channel_order_is_intrinsic(tmp_path):
    """Z then X listed: R = Rz·Rx, so a child offset along +Y goes X-rotation first."""
    text = TINY.replace("OFFSET 10 0 0", "OFFSET 0 10 0").replace(
        "0 0 0 90 0 0 0 90 0", "0 0 0 90 90 0 0 0 0")
    path = tmp_path / "order.bvh"
    path.write_text(text)
    joints, _, _ = load_bvh(path)
    # Rx(90)·(0,10,0) = (0,0,10); then Rz(90)·(0,0,10) = (0,0,10)
    np.testing.assert_allclose(joints[1, 1], [0, 0, 10], atol=1e-12)


@pytest.mark.parametrize("name", FILES)
def test_parser_agrees_with_the_bvh_package(bvh_dir, name):
    import bvh as bvh_package

    path = bvh_dir / f"{name}.bvh"
    ref = bvh_package.Bvh(path.read_text())
    skel, motion, fps = read_bvh(path)
    assert skel.names == ref.get_joints_names()
    assert len(motion) == ref.nframes and fps == pytest.approx(1.0 / ref.frame_time)
    for j, joint in enumerate(skel.names):
        np.testing.assert_allclose(skel.offsets[j], ref.joint_offset(joint))
        assert skel.channels[j] == ref.joint_channels(joint)
        parent = ref.joint_parent(joint)
        assert skel.parents[j] == (-1 if parent is None else skel.names.index(parent.name))
    first = [float(v) for j in skel.names for v in ref.frame_joint_channels(0, j, ref.joint_channels(j))]
    np.testing.assert_allclose(motion[0], first)


@pytest.mark.parametrize("name", FILES)
def test_fk_keeps_bone_lengths(bvh_dir, name):
    skel, _, _ = read_bvh(bvh_dir / f"{name}.bvh")
    joints, _, _ = load_bvh(bvh_dir / f"{name}.bvh")
    for j, p in enumerate(skel.parents):
        if p >= 0 and not any(c.endswith("position") for c in skel.channels[j]):
            length = np.linalg.norm(joints[:, j] - joints[:, p], axis=-1)
            np.testing.assert_allclose(length, np.linalg.norm(skel.offsets[j]), atol=1e-9)


@pytest.fixture(scope="module")
def imported(bvh_dir):
    return {name: bvh_to_t2m(bvh_dir / f"{name}.bvh") for name in FILES}


@pytest.mark.parametrize("name", FILES)
def test_sample_files_import_plausibly(imported, name):
    joints = imported[name]
    assert joints.ndim == 3 and joints.shape[1:] == (22, 3) and joints.dtype == np.float32
    head = joints[:, T2M_SKELETON.index("head"), 1]
    assert 1.3 <= np.median(head) <= 2.2, f"standing head height {np.median(head):.2f} m"
    feet = joints[:, [7, 8, 10, 11], 1].min(1)
    assert joints[..., 1].min() == 0.0 and (feet < 0.1).mean() > 0.9  # feet on the floor
    assert (joints[:, 15, 1] > joints[:, 0, 1]).all()  # head above the pelvis: the up axis is right
    # left is +x when facing +Z: the handedness survived the axis change
    canon = joints_from_features(features_from_joints(joints)).numpy()
    assert (canon[:, 1, 0] > canon[:, 2, 0]).mean() > 0.9


def test_frame_rates(imported, bvh_dir):
    # 30 fps (interpolated), ~120 fps (every 6th frame), 60 fps (every 3rd) -> 20 fps
    assert len(imported["cmu_jumping_jacks"]) == 83  # 125 frames over 4.13 s
    assert len(imported["fair_jumping"]) == 109  # ceil(654 / 6)
    assert len(imported["smpl22_template"]) == 240
    raw, _, _ = load_bvh(bvh_dir / "smpl22_template.bvh")
    assert len(bvh_to_t2m(bvh_dir / "smpl22_template.bvh", fps=60)) == len(raw)


def test_resample_interpolates():
    x = np.arange(7, dtype=np.float64)[:, None, None] * np.ones((1, 2, 3))
    out = resample(x, 30.0, 20.0)
    np.testing.assert_allclose(out[:, 0, 0], [0, 1.5, 3, 4.5, 6])


@pytest.mark.parametrize("name", FILES)
def test_features_recover_the_canonical_joints(imported, name):
    joints = imported[name]
    feats = features_from_joints(joints)
    rec = joints_from_features(feats).numpy()
    # the pipeline's own canonicalised, re-skeletonised joints
    canon = canonical_joints(joints)
    assert np.abs(rec - canon[:-1]).max() <= 1e-3
    lengths = np.linalg.norm(rec[:, 1:] - rec[:, list(T2M_SKELETON.parents[1:])], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(T2M_SKELETON.target_bone_lengths[1:], lengths.shape), atol=1e-4)


def test_jumping_clip_contacts(imported):
    feats = features_from_joints(imported["fair_jumping"])
    rec = joints_from_features(feats).numpy()
    feet = [7, 10, 8, 11]  # contact channel order (§1.1)
    contacts = feats[:-1, FEATURE_GROUPS["contacts"]]
    height = rec[:-1, feet, 1]
    speed = np.linalg.norm(np.diff(rec[:, feet], axis=0), axis=-1) * 20
    still = speed < 0.2
    airborne = height > 0.2
    assert still.sum() > 100 and airborne.sum() > 10
    assert contacts[still].min() == 1.0  # planted feet are in contact
    assert contacts[airborne].max() == 0.0  # feet in the air are not


# -- bad input ---------------------------------------------------------------------------------


def test_unknown_skeleton(tmp_path, bvh_dir):
    text = (bvh_dir / "smpl22_template.bvh").read_text()
    for old, new in (("LeftForeArm", "LeftLowerArm"), ("RightFoot", "RightPaw")):
        text = text.replace(old, new)
    path = tmp_path / "odd.bvh"
    path.write_text(text)
    with pytest.raises(InputError) as e:
        bvh_to_t2m(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: unknown skeleton: cannot map T2M joints right_ankle, left_elbow")
    assert "closest known skeleton: SMPL" in msg and "\n" not in msg


@pytest.mark.parametrize(
    "edit, fault",
    [
        (lambda t: t[: t.rindex("\n", 0, len(t) - 400)],
         "MOTION block truncated: header says 720 frames × 69 channels, found 719"),
        (lambda t: t[: t.index("MOTION")], "no MOTION block"),
        (lambda t: t.replace("Frames: 720", "Frames: x"), "lacks valid 'Frames:'"),
        (lambda t: t.replace("OFFSET 0.069520", "OFFSET zz"), "malformed OFFSET line"),
        (lambda t: "hello\n" + t, "not a BVH file"),
        (lambda t: t.replace("\n-0.159536", "\nnan"), "NaN/inf"),
    ],
)
def test_bad_bvh(tmp_path, bvh_dir, edit, fault):
    path = tmp_path / "bad.bvh"
    path.write_text(edit((bvh_dir / "smpl22_template.bvh").read_text()))
    with pytest.raises(InputError, match=fault.replace("(", r"\(").replace("*", r"\*")) as e:
        bvh_to_t2m(path)
    assert str(e.value).startswith(f"{path}: ")


# -- CLI ---------------------------------------------------------------------------------------


def test_cli_import(tmp_path, bvh_dir, capsys):
    out = tmp_path / "hml"
    rc = main(["import-bvh", str(bvh_dir / "fair_dab.bvh"), str(out)])
    assert rc == 0
    feats = np.load(out / "new_joint_vecs" / "fair_dab.npy", allow_pickle=False)
    joints = np.load(out / "new_joints" / "fair_dab.npy", allow_pickle=False)
    assert feats.shape == (225, 263) and joints.shape == (225, 22, 3)
    assert feats.dtype == np.float32 and joints.dtype == np.float32
    np.testing.assert_allclose(joints_from_features(feats).numpy(), joints)
    assert "Mixamo skeleton, +z up" in capsys.readouterr().out
    assert sorted(p.name for p in out.rglob("*")) == ["fair_dab.npy", "fair_dab.npy", "new_joint_vecs", "new_joints"]


@pytest.mark.parametrize("case", ["truncated", "unknown", "missing"])
def test_cli_bad_input_writes_nothing(tmp_path, bvh_dir, capsys, case):
    text = (bvh_dir / "smpl22_template.bvh").read_text()
    path = tmp_path / "in.bvh"
    if case == "truncated":
        path.write_text(text[: len(text) // 2])
    elif case == "unknown":
        path.write_text(text.replace("Head", "Skull"))
    out = tmp_path / "out"
    rc = main(["import-bvh", str(path), str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and str(path) in err and "Traceback" not in err
    assert not out.exists()


def test_cli_explicit_unit_and_up(tmp_path, bvh_dir, capsys):
    out = tmp_path / "o"
    src = str(bvh_dir / "smpl22_template.bvh")
    rc = main(["import-bvh", src, str(out), "--unit-scale", "1", "--up", "y", "--name", "t"])
    assert rc == 0 and (out / "new_joints" / "t.npy").is_file()
    rc = main(["import-bvh", src, str(out), "--up", "w"])
    assert rc == 2 and "up axis must be one of" in capsys.readouterr().err
