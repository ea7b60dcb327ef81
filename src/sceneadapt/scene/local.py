"""The canonical local scene a clip sees, and the rigid transform between canonical and world frames.

Conventions (shared by the TRUMANS DataModule, the generator and the evaluation set):

* Y is up, metres.
* ``heading`` is an angle in **radians about +Y** (right-handed). Heading 0 faces **+Z**; a body with
  heading ``θ`` faces the world direction ``(sin θ, 0, cos θ)`` (so +π/2 faces +X).
* The canonical frame of a clip has the frame-0 pelvis at the origin in x and z (y is kept: the floor
  stays at y = 0) and the body facing +Z:
  ``p_world = R_y(θ) · p_canon + (x0, 0, z0)`` and ``p_canon = R_y(θ)ᵀ · (p_world − (x0, 0, z0))``,
  with ``R_y(θ) = [[cos θ, 0, sin θ], [0, 1, 0], [−sin θ, 0, cos θ]]`` (docs/facts.md §4.2: the TRUMANS
  loader subtracts the frame-0 pelvis (x, 0, z) and rotates about Y by −heading).
* A local grid has axis order (x, y, z) in the canonical frame; cell ``(i, j, k)`` is the box of size
  ``(extent_hi − extent_lo) / shape`` whose centre is sampled. Default extent x, z ∈ [−2.4, 2.4] m,
  y ∈ [0, 2.4] m (SceneMI's, docs/facts.md §4.4), default shape 24³ (20 cm cells).
* A cell is occupied iff the world SDF at its centre is below half its largest side: SceneMI's rule
  "the nearest scene point is closer than half a cell" (docs/facts.md §4.4, cubic 10 cm cells
  there). Taking the largest side for non-cubic cells (the default 24³ cells are 20 × 10 × 20 cm)
  keeps a thin wall or board (2 cm) visible in some cell whatever its orientation and the heading.
"""

from __future__ import annotations

from typing import Sequence, TypeVar, Union

import numpy as np
import torch

from sceneadapt.scene.sdf import SDFGrid
from sceneadapt.scene.voxel import OccupancyGrid

DEFAULT_EXTENT: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] = ((-2.4, 2.4), (0.0, 2.4), (-2.4, 2.4))
DEFAULT_SHAPE = (24, 24, 24)

ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)
Scalarish = Union[float, np.ndarray, torch.Tensor]


def heading_from_direction(direction_xz: ArrayT) -> ArrayT:
    """Heading (radians about +Y, 0 = +Z) of a facing direction given as ``(..., 2)`` = (x, z)."""
    if isinstance(direction_xz, torch.Tensor):
        return torch.atan2(direction_xz[..., 0], direction_xz[..., 1])
    d = np.asarray(direction_xz)
    return np.arctan2(d[..., 0], d[..., 1])


def _rot_y(heading: torch.Tensor) -> torch.Tensor:
    """``R_y(θ)`` for ``heading (*B,)`` -> ``(*B, 3, 3)``."""
    c, s = torch.cos(heading), torch.sin(heading)
    z, o = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack([c, z, s, z, o, z, -s, z, c], dim=-1).reshape(*heading.shape, 3, 3)


def _transform(points: ArrayT, origin_xz: Scalarish, heading: Scalarish, to_world: bool) -> ArrayT:
    is_np = not isinstance(points, torch.Tensor)
    p = torch.as_tensor(np.asarray(points) if is_np else points)
    dtype = p.dtype if p.is_floating_point() else torch.float32
    p = p.to(dtype)
    th = torch.as_tensor(heading, dtype=dtype, device=p.device)
    o = torch.as_tensor(origin_xz, dtype=dtype, device=p.device)
    if o.shape != (*th.shape, 2):
        raise ValueError(f"origin_xz must have shape (*B, 2) matching heading (*B,) = {tuple(th.shape)}, got {tuple(o.shape)}")
    nb = th.dim()
    if tuple(p.shape[:nb]) != tuple(th.shape) or p.shape[-1] != 3:
        raise ValueError(f"points must have shape (*B, ..., 3) with *B = {tuple(th.shape)}, got {tuple(p.shape)}")
    flat = p.reshape(*th.shape, -1, 3)
    rot = _rot_y(th)  # (*B, 3, 3)
    t = torch.stack([o[..., 0], torch.zeros_like(o[..., 0]), o[..., 1]], dim=-1)[..., None, :]  # (*B, 1, 3)
    if to_world:
        out = flat @ rot.transpose(-1, -2) + t  # R p + t, row vectors
    else:
        out = (flat - t) @ rot  # Rᵀ (p - t)
    out = out.reshape(p.shape)
    return out.numpy() if is_np else out


def to_canonical(points: ArrayT, origin_xz: Scalarish, heading: Scalarish) -> ArrayT:
    """World -> canonical: ``R_y(θ)ᵀ (p − (x0, 0, z0))``.

    Args:
        points: ``(*B, ..., 3)`` (numpy or torch; the result has the same type), e.g. joints (B, T, 22, 3).
        origin_xz: ``(*B, 2)`` world (x, z) of the frame-0 pelvis.
        heading: ``(*B,)`` radians about +Y, 0 = facing +Z.
    """
    return _transform(points, origin_xz, heading, to_world=False)


def to_world(points: ArrayT, origin_xz: Scalarish, heading: Scalarish) -> ArrayT:
    """Canonical -> world, the inverse of :func:`to_canonical` (places generated clips in a scene)."""
    return _transform(points, origin_xz, heading, to_world=True)


def local_cell_centres(
    shape: Sequence[int] = DEFAULT_SHAPE, extent: Sequence[Sequence[float]] = DEFAULT_EXTENT
) -> torch.Tensor:
    """Canonical-frame centres of the local grid cells, ``(X, Y, Z, 3)`` float64."""
    axes = [lo + (torch.arange(n, dtype=torch.float64) + 0.5) * (hi - lo) / n for n, (lo, hi) in zip(shape, extent)]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1)


def local_grid(
    grid: SDFGrid | OccupancyGrid,
    origin_xz: Scalarish,
    heading: Scalarish,
    shape: Sequence[int] = DEFAULT_SHAPE,
    extent: Sequence[Sequence[float]] = DEFAULT_EXTENT,
    kind: str = "occupancy",
    truncation: float | None = None,
) -> torch.Tensor:
    """The canonical local scene around a clip start (module docstring for the conventions).

    Args:
        grid: the world scene; pass an :class:`SDFGrid` (an :class:`OccupancyGrid` is converted with
            :meth:`SDFGrid.from_occupancy` on every call, which is slow for a full room: cache one).
        origin_xz: ``(*B, 2)`` world (x, z) of the frame-0 pelvis.
        heading: ``(*B,)`` frame-0 heading, radians about +Y, 0 = facing +Z.
        shape: cells per axis (x, y, z).
        extent: canonical ``((xlo, xhi), (ylo, yhi), (zlo, zhi))`` metres.
        kind: ``"occupancy"`` (0/1) or ``"tsdf"`` (``clamp(sdf / truncation, −1, 1)``, negative inside).
        truncation: TSDF truncation distance, default the largest cell side.

    Returns:
        ``(*B, X, Y, Z)`` float32 on the grid's device.
    """
    if kind not in ("occupancy", "tsdf"):
        raise ValueError(f"kind must be 'occupancy' or 'tsdf', got {kind!r}")
    sdf = grid if isinstance(grid, SDFGrid) else SDFGrid.from_occupancy(grid)
    th = torch.as_tensor(heading, dtype=torch.float64)
    o = torch.as_tensor(origin_xz, dtype=torch.float64)
    cells = local_cell_centres(shape, extent)
    pts = cells.expand(*th.shape, *cells.shape)
    world = to_world(pts, o, th)
    d = sdf.query(world.to(sdf.device))
    side = torch.tensor([(hi - lo) / n for n, (lo, hi) in zip(shape, extent)], dtype=torch.float64)
    if kind == "occupancy":
        return (d < 0.5 * float(side.max())).to(torch.float32)
    trunc = float(side.max()) if truncation is None else float(truncation)
    return torch.clamp(d / trunc, -1.0, 1.0).to(torch.float32)
