"""load_scene: formats, transforms, Z-up option, and bad input (one clear InputError naming the file)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from sceneadapt.errors import InputError
from sceneadapt.scene import as_parts, load_scene, scene_bounds


def _two_part_scene() -> trimesh.Scene:
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(extents=(1.0, 0.5, 1.0)), node_name="table", transform=trimesh.transformations.translation_matrix((1.0, 0.25, 0.0)))
    scene.add_geometry(trimesh.creation.box(extents=(0.2, 2.0, 0.2)), node_name="pillar",
                       transform=trimesh.transformations.translation_matrix((-1.0, 1.0, 2.0)))
    return scene


@pytest.mark.parametrize("suffix", [".glb", ".obj", ".ply", ".off"])
def test_formats_flatten_transforms(tmp_path, suffix):
    scene = _two_part_scene()
    path = tmp_path / f"room{suffix}"
    if suffix in (".ply", ".off"):  # single-mesh formats: the exporter bakes the transforms
        trimesh.util.concatenate(scene.dump()).export(path)
    else:
        scene.export(path)
    parts = load_scene(path)
    assert all(isinstance(p, trimesh.Trimesh) and len(p.faces) for p in parts)
    # glTF keeps its nodes; trimesh's OBJ reader may merge `o` blocks (components are split later).
    assert len(parts) == {".glb": 2, ".obj": len(parts)}.get(suffix, 1) and len(parts) in (1, 2)
    np.testing.assert_allclose(scene_bounds(parts), [[-1.1, 0.0, -0.5], [1.5, 2.0, 2.1]], atol=1e-6)


def test_z_up_option(tmp_path):
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))  # z is the tall axis in a Z-up file
    box.apply_translation((0.0, 0.0, 1.5))
    path = tmp_path / "zup.ply"
    box.export(path)
    (part,) = load_scene(path, z_up=True)
    np.testing.assert_allclose(part.bounds, [[-0.5, 0.0, -1.0], [0.5, 3.0, 1.0]], atol=1e-9)


def test_scene_object_parts_are_instances():
    parts = as_parts(_two_part_scene())
    assert len(parts) == 2
    assert {tuple(np.round(p.centroid, 6)) for p in parts} == {(1.0, 0.25, 0.0), (-1.0, 1.0, 2.0)}


def _expect_input_error(path, text):
    with pytest.raises(InputError) as e:
        load_scene(path)
    msg = str(e.value)
    assert str(path) in msg and text in msg and "\n" not in msg


def test_bad_inputs(tmp_path):
    empty = tmp_path / "empty.obj"
    empty.write_text("")
    _expect_input_error(empty, "no meshes")
    points = tmp_path / "points.obj"
    points.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    _expect_input_error(points, "no faces")
    nan = tmp_path / "nan.obj"
    nan.write_text("v 0 0 0\nv 1 nan 0\nv 0 1 0\nf 1 2 3\n")
    _expect_input_error(nan, "NaN")
    stl = tmp_path / "room.fbx"
    stl.write_bytes(b"binary")
    _expect_input_error(stl, "unsupported scene file type '.fbx'")
    _expect_input_error(tmp_path / "missing.obj", "file not found")
    garbage = tmp_path / "garbage.glb"
    garbage.write_bytes(b"\x00\x01not a glb")
    _expect_input_error(garbage, "cannot read")


def test_helper_lines_beside_meshes_are_ignored():
    scene = _two_part_scene()
    scene.add_geometry(trimesh.load_path(np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])), node_name="guide")
    assert len(as_parts(scene)) == 2


def test_in_memory_bad_meshes():
    with pytest.raises(InputError, match="no vertices"):
        as_parts(trimesh.Trimesh())
    bad = trimesh.creation.box()
    bad.vertices[0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        as_parts([bad])
    with pytest.raises(InputError, match="not a scene"):
        as_parts(42)
