"""The canonical local scene a clip sees, and the transform between canonical and world frames.

Conventions (shared by the TRUMANS DataModule, the generator and the evaluation set; docs/scene.md):

* Y is up, metres.
* ``heading`` is an angle in **radians about +Y** (right-handed). Heading 0 faces **+Z**; a body with
  heading ``θ`` faces the world direction ``(sin θ, 0, cos θ)`` (so +π/2 faces +X).
* The canonical frame of a clip is the frame its features live in: the frame-0 pelvis at the origin in
  x and z, the body facing +Z, and the body retargeted to the T2M skeleton, which scales the whole clip
  by ``scale`` (target / source leg length) and moves its lowest point to y = 0 (``floor``, in
  canonical metres). So, with ``R_y(θ) = [[cos θ, 0, sin θ], [0, 1, 0], [−sin θ, 0, cos θ]]``::

      p_canon = scale · R_y(θ)ᵀ · (p_world − (x0, 0, z0)) − (0, floor, 0)
      p_world = R_y(θ) · (p_canon + (0, floor, 0)) / scale + (x0, 0, z0)

  ``scale = 1, floor = 0`` for bodies of the T2M proportions standing on y = 0 (the embedded world,
  generated motion). The scene goes through the same transform as the motion, so a body of any size
  meets the obstacles it met in the capture (docs/scene.md, "Registration").
* A local grid has axis order (x, y, z) in the canonical frame; cell ``(i, j, k)`` is the box of size
  ``(extent_hi − extent_lo) / shape``. Default extent x ∈ [−4.4, 4.4], y ∈ [0, 2.4], z ∈ [−4.0, 4.8] m
  and shape 24³ (36.7 × 10 × 36.7 cm cells, the paper's 64 ViT patches): it holds ≥ 95% of the pelvis
  positions of the scene clips and of the evaluation clips (measured in benchmarks/RESULTS.md). The
  grid reaches further forward than back because motion mostly goes forward.
* Occupancy rule ``"collision"`` (default): a cell is occupied iff some point of it is deeper inside
  geometry than the collision tolerance δ = 2 cm, i.e. where a joint would count as colliding
  (:mod:`sceneadapt.metrics.scene`); it is tested at ``samples³`` points spread evenly over the cell.
  ``"near_surface"`` is the earlier rule (SDF at the cell centre below half the largest cell side),
  kept for adapter files trained with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence, TypeVar, Union

import numpy as np
import torch

from sceneadapt.errors import InputError
from sceneadapt.scene.sdf import COLLISION_DELTA, SDFGrid
from sceneadapt.scene.voxel import OccupancyGrid

Extent = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
DEFAULT_EXTENT: Extent = ((-4.4, 4.4), (0.0, 2.4), (-4.0, 4.8))
LEGACY_EXTENT: Extent = ((-2.4, 2.4), (0.0, 2.4), (-2.4, 2.4))  # SceneMI's, before docs/scene.md's measurement
DEFAULT_SHAPE = (24, 24, 24)
OCCUPANCY_RULES = ("collision", "near_surface")
MAX_GRID_CELLS = 256**3  # one local grid; larger asks for gigabytes of SDF queries per clip

FIT_CANDIDATES = 256  # lower bounds :func:`fit_extent` tries for rows of points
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


def _transform(points: ArrayT, origin_xz: Scalarish, heading: Scalarish, to_world: bool, scale: Scalarish = 1.0,
               floor: Scalarish = 0.0) -> ArrayT:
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
    sc = torch.as_tensor(scale, dtype=dtype, device=p.device).expand(th.shape)[..., None, None]
    fl = torch.as_tensor(floor, dtype=dtype, device=p.device).expand(th.shape)[..., None]
    lift = torch.stack([torch.zeros_like(fl), fl, torch.zeros_like(fl)], dim=-1)  # (*B, 1, 3)
    if to_world:
        out = (flat + lift) / sc @ rot.transpose(-1, -2) + t  # R (p + floor) / s + t, row vectors
    else:
        out = sc * ((flat - t) @ rot) - lift  # s Rᵀ (p - t) - floor
    out = out.reshape(p.shape)
    return out.numpy() if is_np else out


def to_canonical(points: ArrayT, origin_xz: Scalarish, heading: Scalarish, scale: Scalarish = 1.0,
                 floor: Scalarish = 0.0) -> ArrayT:
    """World -> canonical: ``scale · R_y(θ)ᵀ (p − (x0, 0, z0)) − (0, floor, 0)``.

    Args:
        points: ``(*B, ..., 3)`` (numpy or torch; the result has the same type), e.g. joints (B, T, 22, 3).
        origin_xz: ``(*B, 2)`` world (x, z) of the frame-0 pelvis.
        heading: ``(*B,)`` radians about +Y, 0 = facing +Z.
        scale, floor: scalars or ``(*B,)``: the retargeting scale and the canonical floor offset (module
            docstring; 1 and 0 for T2M-sized bodies on y = 0).
    """
    return _transform(points, origin_xz, heading, False, scale, floor)


def to_world(points: ArrayT, origin_xz: Scalarish, heading: Scalarish, scale: Scalarish = 1.0,
             floor: Scalarish = 0.0) -> ArrayT:
    """Canonical -> world, the inverse of :func:`to_canonical` (places generated clips in a scene)."""
    return _transform(points, origin_xz, heading, True, scale, floor)


def check_grid(shape: Sequence[int], extent: Sequence[Sequence[float]], where: str = "grid") -> tuple[tuple[int, ...], Extent]:
    """Validated ``(shape, extent)``: three positive cell counts (at most :data:`MAX_GRID_CELLS` in all)
    and three ``(lo, hi)`` pairs with ``lo < hi``; a fault raises :class:`InputError` naming ``where``."""
    try:
        shp = tuple(int(n) for n in shape)
        ext = tuple((float(lo), float(hi)) for lo, hi in extent)
    except (TypeError, ValueError):
        raise InputError(where, f"shape must be 3 cell counts and extent 3 (lo, hi) pairs, got {shape!r}, {extent!r}") from None
    if len(shp) != 3 or len(ext) != 3:
        raise InputError(where, f"shape must be 3 cell counts and extent 3 (lo, hi) pairs, got {shape!r}, {extent!r}")
    if min(shp) < 1 or int(np.prod(shp)) > MAX_GRID_CELLS:
        raise InputError(where, f"shape {list(shp)} must have 1 to {MAX_GRID_CELLS} cells, at least one per axis")
    for axis, (lo, hi) in zip("xyz", ext):
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise InputError(where, f"extent on {axis} must be finite with lo < hi, got [{lo}, {hi}]")
    return shp, ext  # type: ignore[return-value]


@dataclass(frozen=True)
class LocalGridSpec:
    """What a scene encoder was trained on: cells per axis, canonical extent and the occupancy rule.
    Stored with Stage 2 adapter files so that sampling and evaluation build the same grid."""

    shape: tuple[int, int, int] = DEFAULT_SHAPE
    extent: Extent = DEFAULT_EXTENT
    rule: str = "collision"

    def __post_init__(self) -> None:
        shape, extent = check_grid(self.shape, self.extent, "grid_extent")
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "extent", extent)
        if self.rule not in OCCUPANCY_RULES:
            raise InputError("grid_extent", f"rule must be one of {OCCUPANCY_RULES}, got {self.rule!r}")

    def to_dict(self) -> dict:
        return {"shape": list(self.shape), "extent": [list(e) for e in self.extent], "rule": self.rule}

    @classmethod
    def from_dict(cls, d: dict | None) -> "LocalGridSpec":
        """``None`` (a file from before specs were stored) gives :data:`LEGACY_GRID`."""
        if d is None:
            return LEGACY_GRID
        return cls(tuple(d["shape"]), tuple(tuple(e) for e in d["extent"]), str(d.get("rule", "collision")))

    @classmethod
    def from_flat_extent(cls, extent: Sequence[float] | None, **kw) -> "LocalGridSpec":
        """From a recipe's ``[xlo, xhi, ylo, yhi, zlo, zhi]`` (None: the default extent)."""
        if extent is None:
            return cls(**kw)
        e = [float(v) for v in extent]
        if len(e) != 6:
            raise InputError("grid_extent", f"must be [xlo, xhi, ylo, yhi, zlo, zhi], got {list(extent)}")
        return cls(extent=((e[0], e[1]), (e[2], e[3]), (e[4], e[5])), **kw)

    def flat_extent(self) -> list[float]:
        """``[xlo, xhi, ylo, yhi, zlo, zhi]``, the recipes' form (inverse of :meth:`from_flat_extent`)."""
        return [v for lo_hi in self.extent for v in lo_hi]

    def grid(self, sdf: SDFGrid, origin_xz: Scalarish, heading: Scalarish, scale: Scalarish = 1.0,
             floor: Scalarish = 0.0) -> torch.Tensor:
        """:func:`local_grid` with this spec: ``(*B, X, Y, Z)`` float32 0/1."""
        return local_grid(sdf, origin_xz, heading, self.shape, self.extent, rule=self.rule, scale=scale, floor=floor)

    def covers(self, points: torch.Tensor) -> torch.Tensor:
        """``(..., 3)`` canonical points -> ``(...)`` bool, inside the grid's box."""
        lo = torch.tensor([e[0] for e in self.extent], dtype=points.dtype, device=points.device)
        hi = torch.tensor([e[1] for e in self.extent], dtype=points.dtype, device=points.device)
        return ((points >= lo) & (points <= hi)).all(-1)


LEGACY_GRID = LocalGridSpec(extent=LEGACY_EXTENT, rule="near_surface")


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
    *,
    rule: str = "collision",
    scale: Scalarish = 1.0,
    floor: Scalarish = 0.0,
    samples: int = 3,
    delta: float = COLLISION_DELTA,
) -> torch.Tensor:
    """The canonical local scene around a clip start (module docstring for the conventions).

    Args:
        grid: the world scene; pass an :class:`SDFGrid` (an :class:`OccupancyGrid` is converted with
            :meth:`SDFGrid.from_occupancy` on every call, which is slow for a full room: cache one).
        origin_xz: ``(*B, 2)`` world (x, z) of the frame-0 pelvis.
        heading: ``(*B,)`` frame-0 heading, radians about +Y, 0 = facing +Z.
        shape: cells per axis (x, y, z).
        extent: canonical ``((xlo, xhi), (ylo, yhi), (zlo, zhi))`` metres.
        kind: ``"occupancy"`` (0/1) or ``"tsdf"`` (``clamp(sdf / truncation, −1, 1)`` at the cell centres,
            negative inside).
        truncation: TSDF truncation distance, default the largest cell side.
        rule: occupancy rule, ``"collision"`` or ``"near_surface"`` (module docstring).
        scale, floor: the clip's canonical transform (module docstring), scalars or ``(*B,)``.
        samples: points per axis and cell tested by the ``"collision"`` rule.
        delta: the collision tolerance (m) of that rule.

    Returns:
        ``(*B, X, Y, Z)`` float32 on the grid's device.
    """
    if kind not in ("occupancy", "tsdf"):
        raise ValueError(f"kind must be 'occupancy' or 'tsdf', got {kind!r}")
    if rule not in OCCUPANCY_RULES:
        raise ValueError(f"rule must be one of {OCCUPANCY_RULES}, got {rule!r}")
    shape, extent = check_grid(shape, extent)
    sdf = grid if isinstance(grid, SDFGrid) else SDFGrid.from_occupancy(grid)
    th = torch.as_tensor(heading, dtype=torch.float64)
    o = torch.as_tensor(origin_xz, dtype=torch.float64)
    side = torch.tensor([(hi - lo) / n for n, (lo, hi) in zip(shape, extent)], dtype=torch.float64)
    cells = local_cell_centres(shape, extent)
    if kind == "occupancy" and rule == "collision":
        # samples³ points per cell at the centres of an even sub-division: (X, Y, Z, S, 3)
        k = int(samples)
        u = (torch.arange(k, dtype=torch.float64) + 0.5) / k - 0.5
        offsets = torch.stack(torch.meshgrid(u, u, u, indexing="ij"), -1).reshape(-1, 3) * side
        pts = cells[..., None, :] + offsets
        world = to_world(pts.expand(*th.shape, *pts.shape), o, th, scale, floor)
        d = sdf.query(world.to(sdf.device))
        return (d.amin(-1) < -float(delta)).to(torch.float32)
    world = to_world(cells.expand(*th.shape, *cells.shape), o, th, scale, floor)
    d = sdf.query(world.to(sdf.device))
    if kind == "occupancy":
        return (d < 0.5 * float(side.max())).to(torch.float32)
    trunc = float(side.max()) if truncation is None else float(truncation)
    return torch.clamp(d / trunc, -1.0, 1.0).to(torch.float32)


def fit_extent(points: torch.Tensor | np.ndarray, coverage: float,
               lo: Sequence[float | None] = (None, None, None)) -> Extent:
    """Per axis, the shortest ``[lo, hi]`` holding at least ``coverage`` of ``points`` (canonical metres):
    ``(N, 3)`` points, or ``(N, K, 3)`` rows of K points (a frame's joints) where a row is held when all
    its points are. An axis whose ``lo`` is given (e.g. the floor, y = 0) keeps it and gets the smallest
    ``hi`` that holds the share (rows reaching below ``lo`` count as outside). Each axis is fitted on its
    own, so the box holds at least ``coverage`` on every axis and usually less on all three at once
    (:meth:`LocalGridSpec.covers` measures that). For rows the free ``lo`` is searched over at most
    :data:`FIT_CANDIDATES` of the rows' minima (exact up to that many; else the interval may be a little
    wider than the shortest). What benchmarks/bench_grid_extent.py fits a grid extent with.

    >>> x = torch.tensor([0.0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 50, 100], dtype=torch.float64)  # two far outliers
    >>> fit_extent(torch.stack([x - 2, x / 10, 1 - x], dim=1), 0.8, lo=(None, 0.0, None))
    ((-2.0, 7.0), (0.0, 0.9), (-8.0, 1.0))
    >>> rows = torch.stack([torch.stack([x, x, x], 1), torch.stack([x + 1, x + 1, x + 1], 1)], dim=1)  # (12, 2, 3)
    >>> fit_extent(rows, 0.8)[0]
    (0.0, 10.0)
    """
    if not 0.0 < coverage <= 1.0:
        raise ValueError(f"coverage must be in (0, 1], got {coverage}")
    p = torch.as_tensor(points, dtype=torch.float64)
    if p.ndim == 2:
        p = p[:, None]
    if p.ndim != 3 or p.shape[2] != 3 or p.shape[0] == 0 or p.shape[1] == 0:
        raise ValueError(f"points must be a non-empty (N, 3) or (N, K, 3) array, got {tuple(points.shape)}")
    n = p.shape[0]
    k = max(1, math.ceil(coverage * n - 1e-9))  # rows the interval must hold
    out = []
    for a in range(3):
        mins, maxs = p[..., a].amin(1), p[..., a].amax(1)
        if lo[a] is not None:
            start = float(lo[a])
            held = torch.sort(maxs[mins >= start]).values
            if held.numel() < k:
                raise ValueError(f"fewer than {coverage:.0%} of the points lie above lo={start} on axis {'xyz'[a]}")
            out.append((start, float(held[k - 1])))
        elif p.shape[1] == 1:  # points: the shortest window of k sorted values
            v = torch.sort(mins).values
            i = int(torch.argmin(v[k - 1:] - v[: n - k + 1]))
            out.append((float(v[i]), float(v[i + k - 1])))
        else:  # rows: lo is one of the n - k + 1 smallest minima; hi the k-th smallest max of the rows above it
            order = torch.argsort(mins)
            cands = torch.unique(torch.linspace(0, n - k, min(FIT_CANDIDATES, n - k + 1)).round().long())
            best = None
            for c in cands.tolist():
                start = float(mins[order[c]])
                held = maxs[mins >= start]
                hi = float(torch.kthvalue(held, k).values)
                if best is None or hi - start < best[1] - best[0]:
                    best = (start, hi)
            out.append(best)
    return tuple(out)  # type: ignore[return-value]
