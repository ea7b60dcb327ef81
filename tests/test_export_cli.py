"""``sceneadapt export``: every format from a saved sample (in-process), the root form of features
taken from samples.json, BVH input, and bad input as one stderr line with rc 2 and no file."""

from __future__ import annotations

import json

import numpy as np
import pygltflib
import pytest
import trimesh

from sceneadapt.commands import main
from sceneadapt.export.bvh import BVH_NAMES
from sceneadapt.motion import joints_from_features, load_bvh, to_abs_root


@pytest.fixture()
def sample_dir(hml_sample, tmp_path):
    """A generate-like output folder: joints, abs-root features, samples.json."""
    feats = np.load(hml_sample / "new_joint_vecs" / "000612.npy")[:60]
    out = tmp_path / "out"
    out.mkdir()
    np.save(out / "sample00_joints.npy", joints_from_features(feats).numpy())
    np.save(out / "sample00_features.npy", to_abs_root(feats))
    rows = [{"text": "a person waves", "joints": str(out / "sample00_joints.npy"), "features": str(out / "sample00_features.npy")}]
    (out / "samples.json").write_text(json.dumps({"args": {}, "samples": rows}))
    return out


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("fmt", ["bvh", "glb", "mp4", "gif"])
def test_every_format(sample_dir, capsys, fmt):
    assert main(["export", str(sample_dir / "sample00_joints.npy"), "--to", fmt]) == 0
    out = sample_dir / f"sample00.{fmt}"  # named after the sample, without _joints
    assert out.is_file() and out.stat().st_size > 1000
    assert f"-> {out}" in capsys.readouterr().out


def test_npy_from_features_and_root_from_samples_json(sample_dir, capsys):
    joints = np.load(sample_dir / "sample00_joints.npy")
    out = sample_dir / "f.npy"
    assert main(["export", str(sample_dir / "sample00_features.npy"), "--to", "npy", "-o", str(out)]) == 0
    assert "features (abs root)" in capsys.readouterr().out  # listed in samples.json as features
    np.testing.assert_allclose(np.load(out), joints, atol=1e-5)
    # the same file elsewhere is read as relative-root (HumanML3D) unless told
    other = sample_dir.parent / "plain_features.npy"
    other.write_bytes((sample_dir / "sample00_features.npy").read_bytes())
    assert main(["export", str(other), "--to", "npy", "-o", str(sample_dir / "g.npy"), "--root", "abs"]) == 0
    np.testing.assert_allclose(np.load(sample_dir / "g.npy"), joints, atol=1e-5)


def test_bvh_then_glb_with_scene(sample_dir, tmp_path, capsys):
    joints = np.load(sample_dir / "sample00_joints.npy")
    assert main(["export", str(sample_dir / "sample00_joints.npy"), "--to", "bvh", "-o", str(tmp_path / "a.bvh")]) == 0
    back, names, _ = load_bvh(tmp_path / "a.bvh")
    assert np.abs(back[:, [names.index(n) for n in BVH_NAMES]] - joints).max() < 1e-3
    box = trimesh.creation.box(extents=[1, 1, 1])
    box.export(tmp_path / "room.obj")
    assert main(["export", str(tmp_path / "a.bvh"), "--to", "glb", "--scene", str(tmp_path / "room.obj")]) == 0
    doc = pygltflib.GLTF2().load(str(tmp_path / "a.glb"))
    assert len(doc.nodes) == 24
    assert "BVH joints" in capsys.readouterr().out


def test_video_with_scene_reports_collisions(sample_dir, capsys):
    joints = np.load(sample_dir / "sample00_joints.npy")
    box = trimesh.creation.box(extents=[0.6, 1.2, 0.6])
    box.apply_translation([joints[30, 0, 0], 0.6, joints[30, 0, 2]])
    box.export(sample_dir / "room.ply")
    assert main(["export", str(sample_dir / "sample00_joints.npy"), "--to", "gif", "--scene", str(sample_dir / "room.ply")]) == 0
    out = capsys.readouterr().out
    assert "colliding frames in red" in out and " 0 colliding" not in out


def test_unknown_format(sample_dir, capsys):
    assert main(["export", str(sample_dir / "sample00_joints.npy"), "--to", "fbx"]) == 2
    assert "--to: unknown format 'fbx'" in _one_error_line(capsys)
    assert sorted(p.name for p in sample_dir.iterdir()) == ["sample00_features.npy", "sample00_joints.npy", "samples.json"]


def test_nan_features(tmp_path, capsys):
    feats = np.zeros((20, 263), np.float32)
    feats[4, 7] = np.nan
    np.save(tmp_path / "x_features.npy", feats)
    assert main(["export", str(tmp_path / "x_features.npy"), "--to", "bvh"]) == 2
    assert "x_features.npy: features contain 1 NaN/inf values" in _one_error_line(capsys)
    assert not (tmp_path / "x.bvh").exists()


def test_wrong_shape_and_missing(tmp_path, capsys):
    np.save(tmp_path / "j.npy", np.zeros((20, 21, 3), np.float32))
    assert main(["export", str(tmp_path / "j.npy"), "--to", "glb"]) == 2
    assert "j.npy: expected joints (T, 22, 3) or features (T, 263), got shape (20, 21, 3)" in _one_error_line(capsys)
    assert main(["export", str(tmp_path / "nope.npy"), "--to", "glb"]) == 2
    assert "nope.npy: file not found" in _one_error_line(capsys)
    (tmp_path / "t.txt").write_text("x")
    assert main(["export", str(tmp_path / "t.txt"), "--to", "glb"]) == 2
    assert "unsupported input type '.txt'" in _one_error_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["j.npy", "t.txt"]


def test_unwritable_output(sample_dir, tmp_path, capsys):
    (tmp_path / "blocker").write_text("")
    for fmt in ("bvh", "mp4", "npy"):
        assert main(["export", str(sample_dir / "sample00_joints.npy"), "--to", fmt, "-o", str(tmp_path / "blocker" / f"x.{fmt}")]) == 2
        assert "cannot create the output folder" in _one_error_line(capsys)
    assert main(["export", str(sample_dir / "sample00_joints.npy"), "--to", "bvh", "-o", str(tmp_path / "x.glb")]) == 2
    assert "must end in .bvh" in _one_error_line(capsys)
    assert main(["export", str(sample_dir / "sample00_joints.npy"), "--to", "npy"]) == 2
    assert "would overwrite the input" in _one_error_line(capsys)
