"""SMPL body export: a small synthetic body model in SMPL's .npz layout, the pose fitted to its own
posed joints within 1 cm, skinning checked at rest and under a root rotation, pickles refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import roma
import torch
import trimesh

from sceneadapt.commands import main
from sceneadapt.errors import InputError
from sceneadapt.export.smpl import BodyModel, fit_smpl
from sceneadapt.motion.skeleton import T2M_SKELETON

SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
J, PER_JOINT, S = 24, 8, 10


def write_body_model(path: Path, seed: int = 0) -> Path:
    """24 joints in SMPL's tree (rest joints from the T2M offsets, two hands added), a small box of 8
    vertices around each joint, rigid weights, small random shape and pose correctives."""
    rng = np.random.default_rng(seed)
    offsets = np.concatenate([T2M_SKELETON.target_offsets, [[0.08, 0, 0], [-0.08, 0, 0]]]).astype(np.float64)
    rest = np.zeros((J, 3))
    for j in range(1, J):
        rest[j] = rest[SMPL_PARENTS[j]] + offsets[j]
    rest[:, 1] += 0.95  # pelvis height
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64) * 0.03
    v = (rest[:, None, :] + corners[None]).reshape(-1, 3)
    V = len(v)
    reg = np.zeros((J, V))
    weights = np.zeros((V, J))
    for j in range(J):
        reg[j, j * PER_JOINT:(j + 1) * PER_JOINT] = 1 / PER_JOINT
        weights[j * PER_JOINT:(j + 1) * PER_JOINT, j] = 1.0
    box = trimesh.creation.box((1, 1, 1))
    # map the box's vertex order onto ours by position
    order = [int(np.argmin(np.abs(corners / 0.03 - 2 * bv).sum(1))) for bv in box.vertices]
    faces = np.concatenate([np.array(order)[box.faces] + j * PER_JOINT for j in range(J)])
    np.savez(path, v_template=v, shapedirs=rng.normal(0, 0.01, (V, 3, S)), posedirs=rng.normal(0, 0.001, (V, 3, 9 * (J - 1))),
             J_regressor=reg, weights=weights, kintree_table=np.stack([np.array(SMPL_PARENTS), np.arange(J)]),
             f=faces.astype(np.uint32))
    return path


@pytest.fixture(scope="module")
def body(tmp_path_factory) -> tuple[Path, BodyModel]:
    path = write_body_model(tmp_path_factory.mktemp("body") / "SMPL_SYNTH.npz")
    return path, BodyModel.from_npz(path)


def posed_joints(model: BodyModel, T: int = 10, seed: int = 1, betas: torch.Tensor | None = None):
    g = torch.Generator().manual_seed(seed)
    poses = torch.zeros(T, J, 3)
    poses[:, :22] = torch.randn(T, 22, 3, generator=g) * 0.35
    poses[:, 0] = roma.random_rotvec(T)  # any facing
    trans = torch.randn(T, 3, generator=g)
    _, rest = model.rest_joints(torch.zeros(S) if betas is None else betas)
    joints, _ = model.chain(roma.rotvec_to_rotmat(poses), rest, trans)
    return joints[:, :22], poses, trans


def test_fit_recovers_its_own_posed_joints_within_1cm(body):
    _, model = body
    target, _, _ = posed_joints(model)
    fit = fit_smpl(target, model)
    assert fit["poses"].shape == (10, J, 3) and fit["trans"].shape == (10, 3)
    assert float(fit["joint_error"].max()) <= 0.01, fit["joint_error"]


def test_fit_with_betas_recovers_another_body_shape(body):
    """Bone lengths of another shape: the rest-shape guess misses; fitting the shared betas recovers them."""
    _, model = body
    betas = torch.tensor([2.5, -2.0, 1.5, 0, 0, 0, 0, 0, 0, 0])
    target, _, _ = posed_joints(model, T=6, seed=3, betas=betas)
    guess_only = fit_smpl(target, model, steps=0)
    assert float(guess_only["joint_error"].max()) > 0.01
    fit = fit_smpl(target, model, fit_betas=True)
    assert float(fit["joint_error"].max()) <= 0.01, fit["joint_error"]
    torch.testing.assert_close(fit["betas"][:3], betas[:3], atol=0.1, rtol=0)


def test_skinning_at_rest_and_under_a_root_rotation(body):
    _, model = body
    trans = torch.tensor([[0.5, 0.0, -1.0]])
    rest_v = model.vertices(torch.zeros(1, J, 3), torch.zeros(S), trans)[0]
    torch.testing.assert_close(rest_v, model.v_template + trans[0], atol=1e-6, rtol=0)
    turn = torch.zeros(1, J, 3)
    turn[0, 0, 1] = np.pi / 2  # 90 degrees about +Y at the pelvis
    v = model.vertices(turn, torch.zeros(S), torch.zeros(1, 3))[0]
    pelvis = (model.J_regressor @ model.v_template)[0]
    R = roma.rotvec_to_rotmat(turn[0, 0])
    torch.testing.assert_close(v, (model.v_template - pelvis) @ R.T + pelvis, atol=1e-5, rtol=0)


def test_cli_writes_meshes_and_parameters(body, tmp_path, capsys):
    path, model = body
    target, _, _ = posed_joints(model, T=4, seed=2)
    np.save(tmp_path / "j.npy", target.numpy().astype(np.float32))
    assert main(["export-smpl", str(tmp_path / "j.npy"), "--body-model", str(path), "--out", str(tmp_path / "b")]) == 0
    assert "wrote 4 meshes" in capsys.readouterr().out
    meshes = sorted((tmp_path / "b").glob("frame*.obj"))
    assert len(meshes) == 4
    m = trimesh.load(meshes[0], process=False)
    assert m.vertices.shape == (J * PER_JOINT, 3) and len(m.faces) == J * 12
    params = np.load(tmp_path / "b" / "smpl_params.npz", allow_pickle=False)
    assert params["poses"].shape == (4, J, 3) and float(params["joint_error"].max()) <= 0.01


def test_pickles_are_refused(body, tmp_path):
    path, _ = body
    with pytest.raises(InputError, match="never|only"):
        BodyModel.from_npz(tmp_path / "SMPL_NEUTRAL.pkl")
    z = dict(np.load(path))
    z["f"] = np.array([{"a": 1}], dtype=object)
    np.savez(tmp_path / "evil.npz", **z)
    with pytest.raises(InputError, match="pickled"):
        BodyModel.from_npz(tmp_path / "evil.npz")
