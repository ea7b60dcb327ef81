"""to_glb: parsed back with pygltflib and trimesh (independent loaders): node count, animation
duration = frames / fps, and the animated joints — evaluated here from the file's node hierarchy,
keyframes and skin — equal the input joints; the scene mesh travels along."""

from __future__ import annotations

import numpy as np
import pygltflib
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from sceneadapt.errors import InputError
from sceneadapt.export import to_glb
from sceneadapt.export.bvh import BVH_NAMES
from sceneadapt.motion import joints_from_features
from sceneadapt.scene import OccupancyGrid

MM = 1e-3
_NUMPY = {pygltflib.FLOAT: np.float32, pygltflib.UNSIGNED_INT: np.uint32, pygltflib.UNSIGNED_BYTE: np.uint8,
          pygltflib.UNSIGNED_SHORT: np.uint16}
_WIDTH = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def _accessor(doc: pygltflib.GLTF2, index: int) -> np.ndarray:
    acc = doc.accessors[index]
    view = doc.bufferViews[acc.bufferView]
    blob = doc.binary_blob()
    raw = np.frombuffer(blob, dtype=_NUMPY[acc.componentType], count=acc.count * _WIDTH[acc.type],
                        offset=view.byteOffset + (acc.byteOffset or 0))
    return raw.reshape(acc.count, _WIDTH[acc.type])


def _world_transforms(doc: pygltflib.GLTF2, key: int) -> np.ndarray:
    """(22, 4, 4) world matrices of the joint nodes at keyframe ``key`` (TRS from the animation
    where a channel targets the node, else the node's own TRS)."""
    trs = {j: {"translation": np.array(doc.nodes[j].translation or [0, 0, 0], float),
               "rotation": np.array(doc.nodes[j].rotation or [0, 0, 0, 1], float)} for j in range(22)}
    anim = doc.animations[0]
    for ch in anim.channels:
        trs[ch.target.node][ch.target.path] = _accessor(doc, anim.samplers[ch.sampler].output)[key].astype(float)
    parent = {c: p for p in range(22) for c in (doc.nodes[p].children or [])}
    world = np.zeros((22, 4, 4))
    for j in range(22):  # T2M order: parents first
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat(trs[j]["rotation"]).as_matrix()
        m[:3, 3] = trs[j]["translation"]
        world[j] = world[parent[j]] @ m if j in parent else m
    return world


@pytest.fixture(scope="module")
def clip(hml_sample) -> np.ndarray:
    return np.load(hml_sample / "new_joints" / "012314.npy")


@pytest.fixture(scope="module")
def room() -> OccupancyGrid:
    occ = np.zeros((60, 30, 80), dtype=bool)
    occ[10:20, 0:20, 30:50] = True  # a 0.5 x 1.0 x 1.0 m box
    return OccupancyGrid(occ, origin=[-1.5, 0.025, -2.0], spacing=[0.05, 0.05, 0.05])


def test_nodes_and_duration(clip, room, tmp_path):
    path = to_glb(clip, tmp_path / "clip.glb", scene=room, fps=20)
    doc = pygltflib.GLTF2().load(str(path))
    assert len(doc.nodes) == 22 + 1 + 1  # joints, skinned skeleton, scene
    assert [n.name for n in doc.nodes[:22]] == list(BVH_NAMES)
    assert doc.skins[0].joints == list(range(22))
    times = _accessor(doc, doc.animations[0].samplers[0].input)[:, 0]
    assert times.max() == pytest.approx(len(clip) / 20)
    assert len(times) == len(clip) + 1  # the last pose held to the end of its frame
    # trimesh: an independent loader sees the skeleton and the scene geometry
    loaded = trimesh.load(path)
    assert set(loaded.geometry) == {"skeleton", "scene"}
    lo, hi = loaded.geometry["scene"].bounds
    np.testing.assert_allclose(lo, [-1.025, 0.0, -0.525], atol=1e-5)
    np.testing.assert_allclose(hi, [-0.525, 1.0, 0.475], atol=1e-5)


def test_without_scene(clip, tmp_path):
    doc = pygltflib.GLTF2().load(str(to_glb(clip[:30], tmp_path / "clip.glb", fps=30)))
    assert len(doc.nodes) == 23
    assert _accessor(doc, doc.animations[0].samplers[0].input).max() == pytest.approx(1.0)


@pytest.mark.parametrize("rigid", [True, False])
def test_animated_joints_equal_input(clip, hml_sample, tmp_path, rigid):
    if rigid:
        joints = clip
    else:  # generated-like: recovered from perturbed features, bone lengths drift
        feats = np.load(hml_sample / "new_joint_vecs" / "000612.npy")
        joints = joints_from_features(feats + np.random.default_rng(1).normal(0, 0.02, feats.shape).astype(np.float32)).numpy()
    doc = pygltflib.GLTF2().load(str(to_glb(joints, tmp_path / "m.glb")))
    # only the root is translated for a rigid skeleton; every joint for a non-rigid one
    assert sum(c.target.path == "translation" for c in doc.animations[0].channels) == (1 if rigid else 22)
    for key in (0, len(joints) // 2, len(joints) - 1):
        world = _world_transforms(doc, key)
        assert np.abs(world[:, :3, 3] - joints[key]).max() < MM


def test_skin_places_bone_tips_on_joints(clip, tmp_path):
    doc = pygltflib.GLTF2().load(str(to_glb(clip, tmp_path / "m.glb")))
    prim = doc.meshes[doc.nodes[22].mesh].primitives[0]
    pos = _accessor(doc, prim.attributes.POSITION).astype(float)
    joint = _accessor(doc, prim.attributes.JOINTS_0)[:, 0]
    weight = _accessor(doc, prim.attributes.WEIGHTS_0)
    assert (weight[:, 0] == 1).all()
    inv_bind = _accessor(doc, doc.skins[0].inverseBindMatrices).reshape(22, 4, 4).transpose(0, 2, 1)
    key = 77
    skin = _world_transforms(doc, key) @ inv_bind  # (22, 4, 4)
    skinned = np.einsum("vij,vj->vi", skin[joint], np.c_[pos, np.ones(len(pos))])[:, :3]
    tips = np.arange(5, 21 * 24, 6)  # each octahedral bone: 24 vertices, every 6th the tip
    tip_joint = joint[tips]
    assert np.abs(skinned[tips] - clip[key][tip_joint]).max() < MM


def test_scene_mesh_input(clip, tmp_path):
    box = trimesh.creation.box(extents=[1.0, 0.8, 0.5])
    box.apply_translation([1.0, 0.4, 0.0])
    loaded = trimesh.load(to_glb(clip[:10], tmp_path / "m.glb", scene=[box]))
    np.testing.assert_allclose(loaded.geometry["scene"].bounds, box.bounds, atol=1e-6)


def test_bad_input(clip, tmp_path):
    with pytest.raises(InputError, match="NaN"):
        to_glb(np.full((5, 263), np.nan, np.float32), tmp_path / "x.glb")
    with pytest.raises(InputError, match=r"\(T, 22, 3\)"):
        to_glb(np.zeros((5, 24, 3)), tmp_path / "x.glb")
    with pytest.raises(InputError, match="unsupported file type '.gltf'"):
        to_glb(clip, tmp_path / "x.gltf")
    (tmp_path / "f").write_text("")
    with pytest.raises(InputError, match="cannot create the output folder"):
        to_glb(clip, tmp_path / "f" / "x.glb")
    assert [p.name for p in tmp_path.iterdir()] == ["f"]
