"""SDFGrid: agreement with trimesh's exact signed distance on an overlapping-primitives scene,
the outside-the-grid policy, devices/dtypes and gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from sceneadapt.scene import OccupancyGrid, SDFGrid, voxelize

V = 0.02


def overlapping_primitives() -> list[trimesh.Trimesh]:
    """Watertight parts that overlap: a low box, a tall box through its corner, a sphere sunk into
    its top and a cylinder piercing it (concave creases are right angles, resolvable at 2 cm)."""
    a = trimesh.creation.box(extents=(1.0, 0.4, 0.6))
    a.apply_translation((0, 0.2, 0))
    b = trimesh.creation.box(extents=(0.4, 0.8, 0.4))
    b.apply_translation((0.45, 0.4, 0.25))
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.2)
    s.apply_translation((-0.2, 0.4, 0))
    c = trimesh.creation.cylinder(radius=0.1, height=0.9, sections=64)
    c.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
    c.apply_translation((0.1, 0.45, -0.15))
    return [a, b, s, c]


@pytest.fixture(scope="module")
def scene_and_truth():
    parts = overlapping_primitives()
    union = trimesh.boolean.union(parts, engine="manifold")  # exact union of the watertight parts
    assert union.is_watertight
    sdf = SDFGrid.from_occupancy(voxelize(parts, V))
    pts = np.random.default_rng(0).uniform(union.bounds[0], union.bounds[1], (10_000, 3))
    exact = -trimesh.proximity.signed_distance(union, pts)  # trimesh: positive inside
    return sdf, pts, exact


def test_matches_exact_signed_distance(scene_and_truth):
    sdf, pts, exact = scene_and_truth
    d = sdf.query(torch.from_numpy(pts)).numpy()
    far = np.abs(exact) > 2 * V
    assert far.sum() > 5000
    err = np.abs(d - exact)[far]
    assert err.max() < V, err.max()  # within one voxel ...
    assert err.mean() < V / 2, err.mean()  # ... and half a voxel on average
    assert (np.sign(d[far]) == np.sign(exact[far])).mean() >= 0.995
    # Sign also holds for every point more than half a voxel from the surface.
    off = np.abs(exact) > V / 2
    assert (np.sign(d[off]) == np.sign(exact[off])).mean() >= 0.995


def test_sign_convention_and_grid_values():
    box = trimesh.creation.box(extents=(0.4, 0.4, 0.4))
    sdf = SDFGrid.from_occupancy(voxelize(box, V, bounds=[[-0.5] * 3, [0.5] * 3]))
    # Samples sit at odd multiples of 1 cm; the box faces at +-0.2 lie half-way between two samples.
    d = sdf.query(torch.tensor([[0.01, 0.01, 0.01], [0.35, 0.01, 0.01], [0.2, 0.01, 0.01], [0.19, 0.01, 0.01]]))
    torch.testing.assert_close(d, torch.tensor([-0.19, 0.15, 0.0, -0.01]), atol=1e-6, rtol=0)
    assert sdf.values.dtype == torch.float32 and sdf.shape == (50, 50, 50)


def test_outside_the_grid_is_free():
    # A box touching the grid edge: outside the grid is free space, growing with distance.
    box = trimesh.creation.box(extents=(0.4, 0.4, 0.4))
    grid = voxelize(box, V, bounds=[[-0.2, -0.2, -0.2], [0.2, 0.2, 0.2]])
    assert grid.occupancy.all()
    sdf = SDFGrid.from_occupancy(grid)
    assert float(sdf.query(torch.zeros(3))) == pytest.approx(-0.2, abs=V)
    out = sdf.query(torch.tensor([[0.3, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, -1.0, 0.0], [1.0, 1.0, 1.0]]))
    assert (out > 0).all()
    assert out[1] > out[0]
    assert float(out[2]) == pytest.approx(1.0 - 0.19, abs=V)


def test_empty_grid_is_free_everywhere():
    grid = OccupancyGrid(np.zeros((4, 5, 6), bool), np.zeros(3), np.full(3, V))
    d = SDFGrid.from_occupancy(grid).query(torch.rand(100, 3) * 0.1)
    assert torch.isfinite(d).all() and (d > 0).all()


def test_batched_shapes_dtypes_devices_and_gradient(scene_and_truth):
    sdf, pts, _ = scene_and_truth
    p = torch.from_numpy(pts[:2 * 7 * 22]).reshape(2, 7, 22, 3)
    d64 = sdf.query(p)
    assert d64.shape == (2, 7, 22) and d64.dtype == torch.float64
    d32 = sdf.to("cpu").query(p.float())
    assert d32.dtype == torch.float32
    torch.testing.assert_close(d32.double(), d64, atol=1e-5, rtol=0)
    q = p.float().clone().requires_grad_(True)
    sdf.query(q).sum().backward()
    assert torch.isfinite(q.grad).all() and q.grad.abs().sum() > 0
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        sdf.query(torch.zeros(5, 2))


def test_pickles_without_its_query_cache(scene_and_truth):
    import pickle

    sdf, pts, _ = scene_and_truth
    p = torch.from_numpy(pts[:100])
    before = sdf.query(p)  # builds the cached volume
    clone = pickle.loads(pickle.dumps(sdf))
    assert "_vol" not in clone.__dict__
    torch.testing.assert_close(clone.query(p), before)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu(scene_and_truth):
    sdf, pts, _ = scene_and_truth
    p = torch.from_numpy(pts).float()
    torch.testing.assert_close(sdf.to("cuda").query(p.cuda()).cpu(), sdf.query(p), atol=1e-5, rtol=0)
