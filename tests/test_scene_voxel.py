"""voxelize / OccupancyGrid: solid fill (closed, open-shell, overlapping, inward rooms), thin sheets,
TRUMANS Scene/ layout I/O and its bad inputs."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh

from sceneadapt.errors import InputError
from sceneadapt.scene import TRUMANS_LAYOUT, GridLayout, OccupancyGrid, voxelize

V = 0.02


def box(extents, centre) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m


def open_shell(mesh: trimesh.Trimesh, drop_normal) -> trimesh.Trimesh:
    """Remove the faces whose normal is `drop_normal`, like asset-store models without a bottom."""
    m = mesh.copy()
    m.update_faces(~np.isclose(m.face_normals @ np.asarray(drop_normal, float), 1.0))
    m.remove_unreferenced_vertices()
    return m


def centres_inside(grid: OccupancyGrid, solid: trimesh.Trimesh) -> np.ndarray:
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in grid.shape], indexing="ij"), -1).reshape(-1, 3)
    return solid.contains(grid.origin + idx * grid.spacing).reshape(grid.shape)


def test_closed_box_is_exact():
    grid = voxelize(box((0.5, 0.3, 0.4), (0, 0.15, 0)), V)
    assert grid.occupancy.sum() == 25 * 15 * 20
    assert grid.axes == "xyz" and np.allclose(grid.spacing, V)


def test_open_shells_are_solid():
    closed = box((0.6, 0.4, 0.5), (0.1, 0.2, -0.1))
    ref = voxelize(closed, V, bounds=[[-0.5, -0.1, -0.5], [0.5, 0.5, 0.5]]).occupancy
    no_bottom = open_shell(closed, (0, -1, 0))
    no_bottom_back = open_shell(no_bottom, (0, 0, -1))
    for shell in (no_bottom, no_bottom_back):
        assert not shell.is_watertight
        occ = voxelize(shell, V, bounds=[[-0.5, -0.1, -0.5], [0.5, 0.5, 0.5]]).occupancy
        inter = (occ & ref).sum() / (occ | ref).sum()
        assert inter > 0.97, inter  # solid, not a shell (a shell alone would be ~30%)


def test_open_shell_file_end_to_end(tmp_path):
    # An asset-store-like OBJ: a sofa body without its bottom and a backrest without its back face.
    from sceneadapt.scene import load_scene

    body = open_shell(box((1.8, 0.45, 0.9), (0, 0.225, 0)), (0, -1, 0))
    back = open_shell(box((1.8, 0.5, 0.2), (0, 0.7, -0.35)), (0, 0, -1))
    trimesh.util.concatenate([body, back]).export(tmp_path / "sofa.obj")
    grid = voxelize(load_scene(tmp_path / "sofa.obj"), V)
    assert grid.occupied_at(np.array([[0.0, 0.2, 0.0], [0.8, 0.1, 0.4], [0.0, 0.7, -0.35]])).all()
    solid = 90 * 22.5 * 45 + 90 * 25 * 10  # voxels of the two closed boxes (the overlap is 2 cm deep)
    assert grid.occupancy.sum() == pytest.approx(solid, rel=0.05)


def test_seam_split_faces_still_fill():
    # Six faces with unshared vertices (UV seams): no single component encloses anything.
    closed = box((0.4, 0.4, 0.4), (0, 0.2, 0))
    faces = closed.faces
    soup = trimesh.Trimesh(closed.vertices[faces].reshape(-1, 3), np.arange(faces.size).reshape(-1, 3), process=False)
    soup.vertices += np.random.default_rng(0).normal(0, 1e-6, soup.vertices.shape)  # not mergeable
    occ = voxelize(soup, V).occupancy
    assert occ.sum() == pytest.approx(20**3, rel=0.01)


def test_overlapping_parts_union():
    a, b = box((0.5, 0.3, 0.4), (0, 0.15, 0)), box((0.5, 0.3, 0.4), (0.2, 0.25, 0.1))
    union = trimesh.boolean.union([a, b], engine="manifold")
    for scene in ([a, b], trimesh.util.concatenate([a, b])):  # separate parts, or one merged mesh
        grid = voxelize(scene, V)
        truth = centres_inside(grid, union)
        assert (grid.occupancy != truth).sum() <= 2


def test_inward_room_keeps_air_free_and_furniture_solid():
    room = box((3.0, 2.4, 3.0), (0, 1.2, 0))
    room.invert()  # an interior model: normals face the air
    sofa = open_shell(box((1.0, 0.4, 0.6), (0.5, 0.2, 0.3)), (0, -1, 0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing here should warn: the sofa encloses volume
        grid = voxelize(trimesh.util.concatenate([room, sofa]), V)
    assert not grid.occupied_at(np.array([[-0.8, 1.2, -0.8], [0.0, 2.0, 0.0]])).any()  # air
    assert grid.occupied_at(np.array([0.5, 0.2, 0.3])) and grid.occupied_at(np.array([0.5, 0.1, 0.5]))  # sofa inside
    assert grid.occupied_at(np.array([-1.5, 1.0, 0.0]))  # the wall surface itself


def test_thin_sheet_is_one_layer_and_warns():
    quad = trimesh.Trimesh([[0, 0.5, 0], [1, 0.5, 0], [1, 0.5, 1], [0, 0.5, 1]], [[0, 2, 1], [0, 3, 2]])
    with pytest.warns(UserWarning, match="surface layer only"):
        grid = voxelize(quad, V, bounds=[[-0.1, 0.3, -0.1], [1.1, 0.7, 1.1]])
    per_layer = grid.occupancy.sum(axis=(0, 2))
    assert (per_layer > 0).sum() == 1 and per_layer.max() == 50 * 50


def test_tiny_triangles_are_marked():
    tiny = trimesh.creation.icosphere(subdivisions=1, radius=0.004)  # far smaller than a voxel
    tiny.apply_translation((0.1, 0.1, 0.1))
    with pytest.warns(UserWarning):
        grid = voxelize(tiny, V, bounds=[[0, 0, 0], [0.2, 0.2, 0.2]])
    assert grid.occupancy.any() and grid.occupied_at(np.array([0.1, 0.1, 0.1]))


def test_scene_outside_bounds_is_an_error():
    with pytest.raises(InputError, match="outside the grid"):
        voxelize(box((0.2, 0.2, 0.2), (5, 5, 5)), V, bounds=[[0, 0, 0], [1, 1, 1]])


def test_trumans_layout_convention():
    # Reference-facts §4.4: x = i*(300/299)/50 - 3, y = j*(100/99)/50, z = k*(400/399)/50 - 4.
    lay = TRUMANS_LAYOUT
    assert lay.shape == (300, 100, 400)
    i, j, k = 123, 45, 321
    np.testing.assert_allclose(
        np.asarray(lay.origin) + np.array([i, j, k]) * lay.spacing,
        [i * (300 / 299) / 50 - 3, j * (100 / 99) / 50, k * (400 / 399) / 50 - 4],
        atol=1e-12,
    )
    np.testing.assert_allclose(lay.sample_bounds, [[-3, 0, -4], [3, 2, 4]], atol=1e-12)


def test_trumans_save_load_roundtrip(tmp_path):
    grid = voxelize(box((1.0, 0.8, 0.6), (0.5, 0.4, -1.0)), layout=TRUMANS_LAYOUT)
    path = tmp_path / "Scene" / "room.npy"
    grid.save(path)
    back = OccupancyGrid.load(path)
    assert back.layout.same_as(TRUMANS_LAYOUT) and np.array_equal(back.occupancy, grid.occupancy)
    assert back.occupied_at(np.array([0.5, 0.4, -1.0])) and not back.occupied_at(np.array([-2.0, 0.4, 2.0]))
    assert not back.occupied_at(np.array([0.5, -0.5, -1.0]))  # below the floor: outside, free


def test_trumans_bad_files(tmp_path):
    wrong_shape = tmp_path / "wrong_shape.npy"
    np.save(wrong_shape, np.zeros((300, 100, 399), bool))
    with pytest.raises(InputError, match=r"wrong_shape.npy: expected shape \(300, 100, 400\)"):
        OccupancyGrid.load(wrong_shape)
    wrong_dtype = tmp_path / "wrong_dtype.npy"
    np.save(wrong_dtype, np.zeros((300, 100, 400), np.float32))
    with pytest.raises(InputError, match="wrong_dtype.npy: unexpected dtype float32"):
        OccupancyGrid.load(wrong_dtype)
    small = voxelize(box((0.2, 0.2, 0.2), (0, 0.1, 0)), V)
    target = tmp_path / "not_trumans.npy"
    with pytest.raises(ValueError, match="TRUMANS layout"):
        small.save(target)
    assert not target.exists() and not list(tmp_path.glob(".not_trumans*"))


def test_layout_from_bounds_validation():
    lay = GridLayout.from_bounds([[0, 0, 0], [1, 0.5, 0.25]], 0.1)
    assert lay.shape == (10, 5, 3)
    with pytest.raises(ValueError):
        GridLayout.from_bounds([[0, 0, 0], [0, 1, 1]], 0.1)
