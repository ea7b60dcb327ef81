"""Canonical frames (heading about +Y, 0 = +Z) and the local grid a clip sees."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from sceneadapt.scene import (
    SDFGrid,
    heading_from_direction,
    local_cell_centres,
    local_grid,
    to_canonical,
    to_world,
    voxelize,
)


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


def test_local_grid_places_geometry_in_front(room_sdf):
    # Facing +X (heading pi/2), the pillar is straight ahead: canonical +Z, at x = 0.
    occ = local_grid(room_sdf, np.zeros(2), np.pi / 2)
    assert occ.shape == (24, 24, 24) and occ.dtype == torch.float32
    assert set(occ.unique().tolist()) <= {0.0, 1.0}
    centres = local_cell_centres()
    pillar = centres[(occ > 0) & (centres[..., 2] > 0.5)]
    assert pillar[:, 0].abs().max() < 0.45 and (pillar[:, 2] - 1.0).abs().max() < 0.45
    # The thin shelf (behind, at -X) is still seen at 20 cm cells.
    shelf = centres[(occ > 0) & (centres[..., 2] < 0) & (centres[..., 1] < 1.5)]
    assert len(shelf) > 0 and (shelf[:, 2] + 1.0).abs().max() < 0.7
    # The 2 cm vertical board at world x = 0.1 (between 20 cm cell centres) is seen facing +Z.
    occ0 = local_grid(room_sdf, np.zeros(2), 0.0)
    board = centres[(occ0 > 0) & (centres[..., 2] < -0.7)]
    assert len(board) > 0 and (board[:, 0] - 0.1).abs().max() <= 0.11


def test_local_grid_batched_custom_extent_and_tsdf(room_sdf):
    origins = torch.tensor([[0.0, 0.0], [0.5, -0.3]])
    headings = torch.tensor([0.0, 1.0])
    batch = local_grid(room_sdf, origins, headings, shape=(8, 6, 8), extent=((-1.6, 1.6), (0.0, 1.2), (-1.6, 1.6)))
    assert batch.shape == (2, 8, 6, 8)
    single = local_grid(room_sdf, origins[1], headings[1], shape=(8, 6, 8), extent=((-1.6, 1.6), (0.0, 1.2), (-1.6, 1.6)))
    torch.testing.assert_close(batch[1], single)
    tsdf = local_grid(room_sdf, origins, headings, kind="tsdf")
    assert tsdf.shape == (2, 24, 24, 24) and tsdf.min() >= -1 and tsdf.max() <= 1 and (tsdf < 0).any()
    occ = local_grid(room_sdf, origins, headings)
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
