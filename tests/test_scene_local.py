"""Canonical frames (heading about +Y, 0 = +Z) and the local grid a clip sees."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from sceneadapt.errors import InputError
from sceneadapt.scene import LEGACY_GRID, LocalGridSpec, SDFGrid, heading_from_direction, local_cell_centres, local_grid, to_canonical, to_world, voxelize


def test_heading_convention():
    # Heading pi/2 faces +X; the canonical +Z axis maps to the facing direction.
    np.testing.assert_allclose(to_world(np.array([0.0, 0.0, 1.0]), np.zeros(2), np.pi / 2), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(to_world(np.array([0.0, 0.0, 1.0]), np.zeros(2), 0.0), [0, 0, 1], atol=1e-12)
    for th in (0.3, -2.0, 3.0):
        f = to_world(np.array([0.0, 0.0, 1.0]), np.zeros(2), th)
        assert heading_from_direction(f[[0, 2]]) == pytest.approx(th)
    # The origin moves only x and z: the floor stays at y = 0.
    np.testing.assert_allclose(to_canonical(np.array([1.0, 0.9, 2.0]), np.array([1.0, 2.0]), 0.7), [0, 0.9, 0], atol=1e-12)


def test_roundtrip_numpy_and_torch_batched():
    rng = np.random.default_rng(1)
    joints = rng.normal(size=(3, 5, 22, 3))
    origin, heading = rng.normal(size=(3, 2)), rng.uniform(-np.pi, np.pi, 3)
    canon = to_canonical(joints, origin, heading)
    assert isinstance(canon, np.ndarray) and canon.shape == joints.shape
    np.testing.assert_allclose(to_world(canon, origin, heading), joints, atol=1e-12)
    # Per-item equals batched, and torch gives the same numbers.
    np.testing.assert_allclose(canon[1], to_canonical(joints[1], origin[1], heading[1]), atol=1e-12)
    t = to_canonical(torch.from_numpy(joints).float(), torch.from_numpy(origin).float(), torch.from_numpy(heading).float())
    np.testing.assert_allclose(t.numpy(), canon, atol=1e-5)
    with pytest.raises(ValueError, match="origin_xz"):
        to_canonical(joints, origin[:, :1], heading)


@pytest.fixture(scope="module")
def room_sdf():
    pillar = trimesh.creation.box(extents=(0.4, 2.0, 0.4))
    pillar.apply_translation((1.0, 1.0, 0.0))  # 1 m along +X from the origin
    shelf = trimesh.creation.box(extents=(1.0, 0.02, 0.3))  # a 2 cm board
    shelf.apply_translation((-1.0, 1.0, 0.0))
    wall = trimesh.creation.box(extents=(0.02, 2.0, 1.0))  # a thin vertical board between cell centres
    wall.apply_translation((0.1, 1.0, -1.3))
    return SDFGrid.from_occupancy(voxelize([pillar, shelf, wall], 0.02, bounds=[[-1.6, 0, -1.6], [1.6, 2.0, 1.6]]))


LEGACY = dict(extent=LEGACY_GRID.extent, rule="near_surface")


def test_local_grid_places_geometry_in_front(room_sdf):
    # The earlier rule (SDF at the centre below half a cell) at the earlier 20 cm cells: thin boards show.
    # Facing +X (heading pi/2), the pillar is straight ahead: canonical +Z, at x = 0.
    occ = local_grid(room_sdf, np.zeros(2), np.pi / 2, **LEGACY)
    assert occ.shape == (24, 24, 24) and occ.dtype == torch.float32
    assert set(occ.unique().tolist()) <= {0.0, 1.0}
    centres = local_cell_centres(extent=LEGACY_GRID.extent)
    pillar = centres[(occ > 0) & (centres[..., 2] > 0.5)]
    assert pillar[:, 0].abs().max() < 0.45 and (pillar[:, 2] - 1.0).abs().max() < 0.45
    # The thin shelf (behind, at -X) is still seen at 20 cm cells.
    shelf = centres[(occ > 0) & (centres[..., 2] < 0) & (centres[..., 1] < 1.5)]
    assert len(shelf) > 0 and (shelf[:, 2] + 1.0).abs().max() < 0.7
    # The 2 cm vertical board at world x = 0.1 (between 20 cm cell centres) is seen facing +Z.
    occ0 = local_grid(room_sdf, np.zeros(2), 0.0, **LEGACY)
    board = centres[(occ0 > 0) & (centres[..., 2] < -0.7)]
    assert len(board) > 0 and (board[:, 0] - 0.1).abs().max() <= 0.11


def test_local_grid_batched_custom_extent_and_tsdf(room_sdf):
    origins = torch.tensor([[0.0, 0.0], [0.5, -0.3]])
    headings = torch.tensor([0.0, 1.0])
    batch = local_grid(room_sdf, origins, headings, shape=(8, 6, 8), extent=((-1.6, 1.6), (0.0, 1.2), (-1.6, 1.6)))
    assert batch.shape == (2, 8, 6, 8)
    single = local_grid(room_sdf, origins[1], headings[1], shape=(8, 6, 8), extent=((-1.6, 1.6), (0.0, 1.2), (-1.6, 1.6)))
    torch.testing.assert_close(batch[1], single)
    tsdf = local_grid(room_sdf, origins, headings, kind="tsdf", extent=LEGACY_GRID.extent)
    assert tsdf.shape == (2, 24, 24, 24) and tsdf.min() >= -1 and tsdf.max() <= 1 and (tsdf < 0).any()
    occ = local_grid(room_sdf, origins, headings, **LEGACY)
    # Default cells are 20 x 10 x 20 cm: occupied iff the SDF at the centre is below 10 cm (half the
    # largest side); the TSDF truncates at the largest side, 20 cm, so occupied <=> TSDF < 1/2.
    clear = (tsdf - 0.5).abs() > 1e-4  # away from float ties exactly at the threshold
    torch.testing.assert_close(occ[clear], (tsdf < 0.5).float()[clear])
    with pytest.raises(ValueError, match="kind"):
        local_grid(room_sdf, origins, headings, kind="mesh")


def test_local_grid_from_occupancy_equals_from_sdf():
    box = trimesh.creation.box(extents=(0.6, 1.0, 0.6))
    box.apply_translation((0.0, 0.5, 1.2))
    grid = voxelize(box, 0.04, bounds=[[-2.5, 0, -2.5], [2.5, 2.5, 2.5]])
    torch.testing.assert_close(local_grid(grid, np.zeros(2), 0.0), local_grid(SDFGrid.from_occupancy(grid), np.zeros(2), 0.0))


def test_collision_rule_agrees_with_the_metric(room_sdf):
    """A cell is occupied iff one of its sample points is deeper than δ = 2 cm: the 2 cm boards, which no
    joint can collide with at δ = 2 cm, are empty; the pillar is there; brute force agrees."""
    ext = ((-1.6, 1.6), (0.0, 2.0), (-1.6, 1.6))
    occ = local_grid(room_sdf, np.zeros(2), 0.0, shape=(8, 5, 8), extent=ext, samples=3)
    centres = local_cell_centres((8, 5, 8), ext)
    side = torch.tensor([0.4, 0.4, 0.4], dtype=torch.float64)
    u = (torch.arange(3, dtype=torch.float64) + 0.5) / 3 - 0.5
    offs = torch.stack(torch.meshgrid(u, u, u, indexing="ij"), -1).reshape(-1, 3) * side
    deep = room_sdf.query((centres[..., None, :] + offs).float()).amin(-1) < -0.02
    torch.testing.assert_close(occ, deep.float())
    filled = centres[occ > 0]
    assert len(filled) > 0 and ((filled[:, 0] - 1.0).abs() < 0.45).all()  # only the 40 cm pillar at x = 1
    # an 8 cm board (deepest point 4 cm inside) shows up under the same rule
    board = trimesh.creation.box(extents=(1.0, 0.08, 0.6))
    board.apply_translation((0.0, 0.7, 0.8))
    sdf = SDFGrid.from_occupancy(voxelize([board], 0.02, bounds=[[-1.6, 0, -1.6], [1.6, 2.0, 1.6]]))
    assert local_grid(sdf, np.zeros(2), 0.0, shape=(8, 20, 8), extent=ext).sum() > 0


def test_solid_outside_closes_the_room():
    """With outside="solid" (TRUMANS Scene/ grids) space beyond the x/z faces is geometry, deepening
    with the distance; under the floor and above the grid stay free; "free" keeps the old policy."""
    pillar = trimesh.creation.box(extents=(0.2, 1.0, 0.2))
    pillar.apply_translation((0.0, 0.5, 0.0))
    occ = voxelize([pillar], 0.05, bounds=[[-1.0, 0, -1.0], [1.0, 2.0, 1.0]])
    solid, free = SDFGrid.from_occupancy(occ, "solid"), SDFGrid.from_occupancy(occ, "free")
    pts = torch.tensor([[1.5, 1.0, 0.0], [3.0, 1.0, 0.0], [0.0, 1.0, -2.0], [0.5, -0.5, 0.5], [0.5, 3.0, 0.5], [0.5, 1.0, 0.5]])
    ds, df = solid.query(pts), free.query(pts)
    assert ds[0] < -0.3 and ds[1] < ds[0] - 1.0 and ds[2] < -0.5  # beyond x / z: inside, deeper further out
    assert ds[3] > 0 and ds[4] > 0 and (df[:3] > 0).all()  # below / above free; "free" everywhere outside
    assert 0.0 < ds[5] < df[5] + 1e-6  # inside the grid the walls beyond the faces are the nearest geometry
    # continuous across a face: just inside vs just outside differ by about the step
    inside, outside = solid.query(torch.tensor([[0.99, 1.0, 0.3], [1.01, 1.0, 0.3]]))
    assert abs(float(inside - outside) - 0.02) < 0.03
    # a local grid looking past the face sees the solid wall
    g = local_grid(solid, np.zeros(2), np.pi / 2, shape=(8, 4, 8), extent=((-1.6, 1.6), (0.0, 2.0), (-1.6, 1.6)))
    assert g[:, :, -1].all() and not g[:, :, 4].all()
    with pytest.raises(ValueError, match="outside"):
        SDFGrid.from_occupancy(occ, "walls")


def test_scaled_transform_roundtrip_and_grid_follows_it():
    """The canonical frame of a retargeted body: p_c = s R^T (p - o) - (0, floor, 0); the grid built with
    the same (scale, floor) maps a world obstacle where the scaled motion meets it."""
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(2, 7, 3))
    o, h, s, f = rng.normal(size=(2, 2)), rng.uniform(-3, 3, 2), np.array([0.85, 1.15]), np.array([0.03, -0.02])
    c = to_canonical(pts, o, h, s, f)
    np.testing.assert_allclose(to_world(c, o, h, s, f), pts, atol=1e-12)
    np.testing.assert_allclose(c[0, :, 1], 0.85 * pts[0, :, 1] - 0.03, atol=1e-12)
    box = trimesh.creation.box(extents=(0.4, 2.0, 0.4))
    box.apply_translation((0.0, 1.0, 1.0))  # 1 m ahead in the world
    sdf = SDFGrid.from_occupancy(voxelize([box], 0.02, bounds=[[-2, 0, -2], [2, 2, 2]]))
    ext = ((-2.0, 2.0), (0.0, 2.0), (-2.0, 2.0))
    g = local_grid(sdf, np.zeros(2), 0.0, shape=(20, 10, 20), extent=ext, scale=1.5)
    zc = local_cell_centres((20, 10, 20), ext)[..., 2][g > 0]
    assert (zc - 1.5).abs().max() < 0.45  # the obstacle is 1.5 canonical metres ahead of a 1.5x-scaled clip


def test_grid_spec_validation_and_legacy():
    spec = LocalGridSpec()
    assert LocalGridSpec.from_dict(spec.to_dict()) == spec
    assert LocalGridSpec.from_dict(None) == LEGACY_GRID
    assert LocalGridSpec.from_flat_extent([-1, 1, 0, 2, -1, 3]).extent == ((-1, 1), (0, 2), (-1, 3))
    assert LocalGridSpec.from_flat_extent(spec.flat_extent()) == spec
    covered = spec.covers(torch.tensor([[0.0, 1.0, 4.7], [0.0, 1.0, -4.1], [4.5, 1.0, 0.0]]))
    assert covered.tolist() == [True, False, False]
    for bad, msg in (({"extent": ((1, 1), (0, 2), (-1, 1))}, "lo < hi"), ({"shape": (24, 0, 24)}, "cells"),
                     ({"rule": "nearest"}, "rule")):
        with pytest.raises(InputError, match=msg):
            LocalGridSpec(**bad)
    with pytest.raises(InputError, match="xlo"):
        LocalGridSpec.from_flat_extent([0, 1, 2])
