"""SDFGrid.query's gradient in the query points: float64 gradcheck inside cells, just either side of a
cell face (the interpolant's kink), beyond the grid under both outside policies, and what it is exactly on
a face (the upper cell's one-sided slope) and on the grid's outer face (no slope along that axis)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sceneadapt.scene import OccupancyGrid, SDFGrid

H = 0.1  # m: sample spacing


def _grid(outside: str) -> SDFGrid:
    """A 10 × 8 × 10 room with a box in it, values in float64 (gradcheck's precision)."""
    occ = np.zeros((10, 8, 10), dtype=bool)
    occ[3:6, 0:4, 4:7] = True
    sdf = SDFGrid.from_occupancy(OccupancyGrid(occ, np.zeros(3), np.full(3, H)), outside=outside)
    return SDFGrid(sdf.values.double(), sdf.origin, sdf.spacing, outside)


def _points(*rows) -> torch.Tensor:
    return torch.tensor(rows, dtype=torch.float64, requires_grad=True)


@pytest.mark.parametrize("outside", ["free", "solid"])
def test_gradcheck_inside_cells_and_beside_faces(outside):
    sdf = _grid(outside)
    eps = 1e-3 * H  # either side of the face x = 0.4 m (sample 4): the slope is the cell's on that side
    pts = _points([0.23, 0.17, 0.31], [0.4 - eps, 0.25, 0.55], [0.4 + eps, 0.25, 0.55], [0.71, 0.52, 0.28])
    assert torch.autograd.gradcheck(sdf.query, (pts,), eps=1e-6, atol=1e-6)


@pytest.mark.parametrize("outside", ["free", "solid"])
def test_gradcheck_beyond_the_grid(outside):
    sdf = _grid(outside)  # samples span [0, 0.9] on each axis
    pts = _points([-0.3, 0.35, 0.42], [0.45, 1.3, 0.33], [1.2, 0.2, 1.25], [0.52, -0.4, 0.61], [0.33, 0.45, -0.2])
    assert torch.autograd.gradcheck(sdf.query, (pts,), eps=1e-6, atol=1e-6)
    grad, = torch.autograd.grad(sdf.query(pts).sum(), pts)
    assert bool(torch.isfinite(grad).all())


def test_gradient_on_a_face_is_the_upper_cells_slope():
    sdf = _grid("free")
    on = _points([0.4, 0.25, 0.55])
    above = _points([0.4 + 1e-4 * H, 0.25, 0.55])
    g_on, = torch.autograd.grad(sdf.query(on).sum(), on)
    g_above, = torch.autograd.grad(sdf.query(above).sum(), above)
    assert torch.allclose(g_on[0, 0], g_above[0, 0], atol=1e-9)
    below = _points([0.4 - 1e-4 * H, 0.25, 0.55])
    g_below, = torch.autograd.grad(sdf.query(below).sum(), below)
    assert not torch.allclose(g_on[0, 0], g_below[0, 0], atol=1e-6)  # a kink there: the two sides differ


def test_no_slope_along_the_axis_on_the_outer_face():
    sdf = _grid("free")
    pts = _points([0.0, 0.35, 0.42], [0.27, 0.0, 0.72])  # on the x = 0 and the y = 0 face
    grad, = torch.autograd.grad(sdf.query(pts).sum(), pts)
    assert float(grad[0, 0]) == 0.0 and float(grad[1, 1]) == 0.0
    assert float(grad[0, 1:].abs().sum()) > 0 and float(grad[1, [0, 2]].abs().sum()) > 0  # the tangential slope stays


def test_solid_beyond_a_wall_deepens_at_unit_rate():
    sdf = _grid("solid")
    pts = _points([-0.3, 0.35, 0.42])
    grad, = torch.autograd.grad(sdf.query(pts).sum(), pts)
    assert torch.allclose(grad[0, 0], torch.tensor(1.0, dtype=torch.float64))  # d falls as x goes further below 0


def test_gradient_after_a_query_under_inference_mode():
    sdf = _grid("free")
    with torch.inference_mode():
        sdf.query(torch.zeros(1, 3, dtype=torch.float64))  # caches the volume as an inference tensor
    pts = _points([0.23, 0.17, 0.31])
    grad, = torch.autograd.grad(sdf.query(pts).sum(), pts)
    assert bool(torch.isfinite(grad).all()) and float(grad.abs().sum()) > 0
