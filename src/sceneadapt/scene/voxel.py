"""Solid occupancy grids: robust voxelisation of (possibly open) scene meshes, TRUMANS ``Scene/`` I/O.

Grid convention (used by every scene module): ``occupancy[i, j, k]`` is the sample at the world point
``origin + (i, j, k) * spacing`` (metres, Y-up), axis order (x, y, z). A voxel is the cell of size
``spacing`` centred on its sample.

Voxelisation method (:func:`voxelize`), chosen so that open shells, which is what real furniture and
room models from asset stores are, still give solid occupancy:

1. **Winding-number inside test on grid lines.** For each axis, every grid line of voxel centres
   parallel to that axis is intersected exactly with every triangle (a 2-D point-in-triangle test
   in the projected plane; line positions carry a tiny irrational offset and edge functions are
   evaluated in a canonical vertex order, so a line through a shared edge is counted once).
   Each crossing carries the sign of the triangle normal along the line. Along a ray from a voxel
   centre, the signed crossing count is that ray's winding number; the mean over the six axis rays
   (+x, -x, +y, -y, +z, -z) estimates the generalised winding number ``w``, and the centre is inside
   iff ``w > 1/2``. For a closed mesh every ray gives the exact answer; for a shell missing one or
   two faces, four or five of the six rays still do, so it is filled; an inward-facing room
   envelope (normals toward the air) gives ``w < 0`` in the room and does *not* fill the air.
2. **Per part and per connected component.** ``w`` is computed for each part (file geometry) and
   for each connected component of it (vertices merged by position), and a centre is inside if any
   of them says so. Winding numbers add, so overlapping parts are a union (parity would cancel);
   per-component tests keep an inward room shell from cancelling the furniture standing in it,
   and the part-level test fills objects whose faces are disconnected at UV seams.
3. **Thin geometry.** The voxel nearest to each crossing (and to the vertices of triangles too
   small to meet any grid line) is marked as surface; surface voxels are added where they are not
   next to an inside voxel, so zero-thickness sheets (a wall plane, a table top quad) are one voxel
   thick, while solids keep their centre-sampled boundary (no half-voxel outward bias in the SDF).

If no voxel ends up inside any part, a ``UserWarning`` says the occupancy is a surface layer only;
a scene entirely outside the bounds raises :class:`InputError`. Neither case passes silently.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import trimesh
from scipy import ndimage

from sceneadapt.errors import InputError
from sceneadapt.io import load_npy, save_npy
from sceneadapt.limits import check_limit
from sceneadapt.scene.mesh import SceneLike, as_parts, scene_bounds

AXES = "xyz"

# Line offsets as a fraction of the spacing: irrational-ish, so a grid line essentially never
# passes exactly through a mesh vertex or edge of primitives placed at round coordinates.
_LINE_JITTER = (1.0e-7 * (np.sqrt(2.0) - 1.0), 1.0e-7 * (np.sqrt(3.0) - 1.0), 1.0e-7 * (np.sqrt(5.0) - 2.0))
_MAX_CANDIDATES = 1 << 21  # (triangle, line) pairs tested per chunk: bounds memory to ~100 MB


@dataclass(frozen=True)
class GridLayout:
    """Where a grid's samples lie: sample ``(i, j, k)`` is at ``origin + (i, j, k) * spacing``."""

    origin: tuple[float, float, float]
    spacing: tuple[float, float, float]
    shape: tuple[int, int, int]

    @classmethod
    def from_bounds(cls, bounds: np.ndarray | Sequence[Sequence[float]], voxel: float) -> "GridLayout":
        """Cubic cells of side ``voxel`` tiling ``bounds = [[xmin, ymin, zmin], [xmax, ymax, zmax]]``;
        samples at the cell centres."""
        b = np.asarray(bounds, dtype=np.float64)
        if b.shape != (2, 3) or not np.isfinite(b).all() or (b[1] <= b[0]).any():
            raise ValueError(f"bounds must be [[xmin, ymin, zmin], [xmax, ymax, zmax]] with max > min, got {b.tolist()}")
        if not voxel > 0:
            raise ValueError(f"voxel size must be positive, got {voxel}")
        shape = np.maximum(np.ceil((b[1] - b[0]) / voxel - 1e-9), 1).astype(int)
        origin = b[0] + 0.5 * voxel
        return cls(tuple(origin.tolist()), (float(voxel),) * 3, tuple(int(s) for s in shape))

    @classmethod
    def trumans(cls) -> "GridLayout":
        """The TRUMANS ``Scene/`` layout: (300, 100, 400) samples spanning x∈[−3, 3], y∈[0, 2],
        z∈[−4, 4] m *endpoint-inclusive*, i.e. ``x = i·(300/299)/50 − 3`` (docs/facts.md §4.4),
        a spacing of 6/299, 2/99, 8/399 m (≈ 2 cm)."""
        return cls((-3.0, 0.0, -4.0), (6.0 / 299.0, 2.0 / 99.0, 8.0 / 399.0), (300, 100, 400))

    def axis_centres(self, axis: int) -> np.ndarray:
        """Sample coordinates (metres) along ``axis``, shape ``(shape[axis],)``."""
        return self.origin[axis] + np.arange(self.shape[axis]) * self.spacing[axis]

    @property
    def sample_bounds(self) -> np.ndarray:
        """``(2, 3)`` box spanned by the samples (first and last centres)."""
        o = np.asarray(self.origin)
        return np.stack([o, o + (np.asarray(self.shape) - 1) * np.asarray(self.spacing)])

    def same_as(self, other: "GridLayout", tol: float = 1e-9) -> bool:
        return self.shape == other.shape and np.allclose(self.origin, other.origin, atol=tol) and np.allclose(
            self.spacing, other.spacing, atol=tol
        )


TRUMANS_LAYOUT = GridLayout.trumans()


@dataclass
class OccupancyGrid:
    """Boolean solid occupancy, axis order (x, y, z), Y-up, metres.

    Attributes:
        occupancy: ``(X, Y, Z)`` bool array.
        origin: ``(3,)`` world position of sample ``(0, 0, 0)``.
        spacing: ``(3,)`` sample spacing per axis.
    """

    occupancy: np.ndarray
    origin: np.ndarray
    spacing: np.ndarray
    axes: str = AXES

    def __post_init__(self) -> None:
        self.occupancy = np.asarray(self.occupancy)
        if self.occupancy.dtype != np.bool_ or self.occupancy.ndim != 3:
            raise ValueError(f"occupancy must be a 3-d bool array, got {self.occupancy.dtype} {self.occupancy.shape}")
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        self.spacing = np.asarray(self.spacing, dtype=np.float64).reshape(3)
        if self.axes != AXES:
            raise ValueError(f"axis order must be {AXES!r}, got {self.axes!r}")

    @classmethod
    def from_layout(cls, occupancy: np.ndarray, layout: GridLayout) -> "OccupancyGrid":
        if tuple(occupancy.shape) != layout.shape:
            raise ValueError(f"occupancy shape {occupancy.shape} does not match layout {layout.shape}")
        return cls(occupancy, np.array(layout.origin), np.array(layout.spacing))

    @property
    def layout(self) -> GridLayout:
        return GridLayout(tuple(self.origin.tolist()), tuple(self.spacing.tolist()), tuple(self.occupancy.shape))

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.occupancy.shape)

    def occupied_at(self, points: np.ndarray) -> np.ndarray:
        """Nearest-sample lookup, ``(..., 3)`` metres -> ``(...)`` bool; outside the grid is free."""
        p = np.asarray(points, dtype=np.float64)
        idx = np.rint((p - self.origin) / self.spacing).astype(np.int64)
        inside = ((idx >= 0) & (idx < np.asarray(self.shape))).all(axis=-1)
        idx = np.clip(idx, 0, np.asarray(self.shape) - 1)
        return self.occupancy[idx[..., 0], idx[..., 1], idx[..., 2]] & inside

    def save(self, path: str | os.PathLike) -> None:
        """Write the TRUMANS ``Scene/<name>.npy`` file: the bare bool (300, 100, 400) array (atomic).

        The file carries no origin/spacing (the release's layout is implied), so only grids in the
        TRUMANS layout can be saved; voxelise with ``layout=TRUMANS_LAYOUT`` to get one.
        """
        if not self.layout.same_as(TRUMANS_LAYOUT):
            raise ValueError(
                f"only grids in the TRUMANS layout can be saved as Scene/ files "
                f"(shape {TRUMANS_LAYOUT.shape}, origin {TRUMANS_LAYOUT.origin}); this one is {self.layout}"
            )
        save_npy(path, self.occupancy)

    @classmethod
    def load(cls, path: str | os.PathLike, layout: GridLayout = TRUMANS_LAYOUT) -> "OccupancyGrid":
        """Read a TRUMANS ``Scene/<name>.npy`` occupancy (bool, ``layout.shape``); faults -> InputError."""
        arr = load_npy(path, shape=layout.shape, dtype_kind="b")
        return cls.from_layout(np.ascontiguousarray(arr), layout)


def _edge_functions(p2: np.ndarray, pu: np.ndarray, pv: np.ndarray) -> list[np.ndarray]:
    """Edge functions of points ``(pu, pv)`` against the three edges of projected triangles
    ``p2 (M, 3, 2)``; ``w[k]`` belongs to the edge opposite vertex k. Each edge is evaluated from its
    lexicographically smaller end, so two triangles sharing an edge get exactly opposite values."""
    out = []
    for a, b in ((1, 2), (2, 0), (0, 1)):
        pa, pb = p2[:, a], p2[:, b]
        swap = (pa[:, 0] > pb[:, 0]) | ((pa[:, 0] == pb[:, 0]) & (pa[:, 1] > pb[:, 1]))
        lo = np.where(swap[:, None], pb, pa)
        hi = np.where(swap[:, None], pa, pb)
        e = (hi[:, 0] - lo[:, 0]) * (pv - lo[:, 1]) - (hi[:, 1] - lo[:, 1]) * (pu - lo[:, 0])
        out.append(np.where(swap, -e, e))
    return out


def _axis_crossings(tris: np.ndarray, layout: GridLayout, axis: int) -> dict[str, np.ndarray]:
    """Exact crossings of every grid line parallel to ``axis`` with triangles ``tris (F, 3, 3)``.

    Returns arrays ``iu, iv`` (line index on the two other axes, cyclic order), ``s`` (coordinate
    along ``axis``), ``sign`` (+1 when the normal points along +axis) and ``tri`` (triangle index).
    """
    u, v = (axis + 1) % 3, (axis + 2) % 3
    hu, hv = layout.spacing[u], layout.spacing[v]
    ou = layout.origin[u] + _LINE_JITTER[u] * hu
    ov = layout.origin[v] + _LINE_JITTER[v] * hv
    p2 = tris[:, :, [u, v]]
    d1, d2 = p2[:, 1] - p2[:, 0], p2[:, 2] - p2[:, 0]
    area2 = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]  # = normal component along `axis`
    i0 = np.clip(np.ceil((p2[:, :, 0].min(1) - ou) / hu), 0, layout.shape[u]).astype(np.int64)
    i1 = np.clip(np.floor((p2[:, :, 0].max(1) - ou) / hu), -1, layout.shape[u] - 1).astype(np.int64)
    j0 = np.clip(np.ceil((p2[:, :, 1].min(1) - ov) / hv), 0, layout.shape[v]).astype(np.int64)
    j1 = np.clip(np.floor((p2[:, :, 1].max(1) - ov) / hv), -1, layout.shape[v] - 1).astype(np.int64)
    ni, nj = np.maximum(i1 - i0 + 1, 0), np.maximum(j1 - j0 + 1, 0)
    count = np.where(area2 != 0, ni * nj, 0)
    faces = np.nonzero(count)[0]
    parts: list[dict[str, np.ndarray]] = []
    # Chunk the faces so that at most ~_MAX_CANDIDATES (triangle, line) pairs are live at once.
    csum = np.cumsum(count[faces])
    starts = np.searchsorted(csum, np.arange(0, csum[-1] if len(csum) else 0, _MAX_CANDIDATES), side="right")
    bounds = list(starts) + [len(faces)]
    for a, b in zip(bounds[:-1], bounds[1:]):
        f = faces[a : max(b, a + 1)]
        c = count[f]
        rep = np.repeat(np.arange(len(f)), c)
        local = np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c)
        fr = f[rep]
        ii = i0[fr] + local // nj[fr]
        jj = j0[fr] + local % nj[fr]
        pu, pv = ou + ii * hu, ov + jj * hv
        w = _edge_functions(p2[fr], pu, pv)
        sgn = np.sign(area2[fr])
        hit = (w[0] * sgn > 0) & (w[1] * sgn > 0) & (w[2] * sgn > 0)
        if not hit.any():
            continue
        fr, ii, jj, sgn = fr[hit], ii[hit], jj[hit], sgn[hit]
        w0, w1, w2 = w[0][hit], w[1][hit], w[2][hit]
        za = tris[fr][:, :, axis]
        s = (w0 * za[:, 0] + w1 * za[:, 1] + w2 * za[:, 2]) / (w0 + w1 + w2)
        parts.append({"iu": ii, "iv": jj, "s": s, "sign": sgn.astype(np.int8), "tri": fr})
    if not parts:
        empty = np.zeros(0, np.int64)
        return {"iu": empty, "iv": empty, "s": np.zeros(0), "sign": np.zeros(0, np.int8), "tri": empty}
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _select(cross: dict[str, np.ndarray], keep: np.ndarray) -> dict[str, np.ndarray]:
    return {k: a[keep] for k, a in cross.items()}


def _inside_box(crossings: Sequence[dict[str, np.ndarray]], layout: GridLayout, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Winding-number inside test (module docstring, step 1) for the voxels ``lo..hi`` (inclusive
    index box) from the crossings of one mesh whose triangles all lie within that box.
    Returns ``(hi - lo + 1)`` bool array."""
    size = hi - lo + 1
    votes = np.zeros(tuple(size), dtype=np.int16)
    for axis, cross in enumerate(crossings):
        u, v = (axis + 1) % 3, (axis + 2) % 3
        fshape = list(size)
        fshape[axis] += 1
        field = np.zeros(fshape, dtype=np.int16)
        # Deposit each crossing at the first voxel centre beyond it along +axis; a cumulative sum
        # then gives C(v) = signed crossings before the centre, and the total per line.
        # The centre is taken at the same jittered position the lines through it use, so that
        # all six rays start from one point (a face exactly on a centre plane is decided once).
        start = layout.origin[axis] + _LINE_JITTER[axis] * layout.spacing[axis]
        k = np.floor((cross["s"] - start) / layout.spacing[axis]).astype(np.int64) + 1 - lo[axis]
        k = np.clip(k, 0, size[axis])
        idx = [None, None, None]
        idx[axis] = k
        idx[u] = np.clip(cross["iu"] - lo[u], 0, size[u] - 1)
        idx[v] = np.clip(cross["iv"] - lo[v], 0, size[v] - 1)
        np.add.at(field, tuple(idx), cross["sign"].astype(np.int16))
        before = np.cumsum(field, axis=axis, dtype=np.int16)
        total = np.take(before, [size[axis]], axis=axis)
        before = np.take(before, np.arange(size[axis]), axis=axis)
        # Ray along +axis sees total - C crossings, ray along -axis sees -C: winding sum total - 2C.
        votes += total - 2 * before
    # Mean over six rays > 1/2  <=>  sum of the six signed counts > 3.
    return votes > 3


def _index_box(points: np.ndarray, layout: GridLayout) -> tuple[np.ndarray, np.ndarray]:
    o, h, n = np.asarray(layout.origin), np.asarray(layout.spacing), np.asarray(layout.shape)
    lo = np.clip(np.floor((points.min(0) - o) / h).astype(np.int64), 0, n - 1)
    hi = np.clip(np.ceil((points.max(0) - o) / h).astype(np.int64), 0, n - 1)
    return lo, hi


def _component_labels(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Triangles ``(F, 3, 3)`` and their connected-component labels, vertices merged by position."""
    m = trimesh.Trimesh(mesh.vertices.copy(), mesh.faces.copy(), process=False)
    m.merge_vertices(merge_tex=True, merge_norm=True)
    labels = trimesh.graph.connected_component_labels(m.face_adjacency, node_count=len(m.faces))
    return np.asarray(m.triangles, dtype=np.float64), labels


def voxelize(
    scene: SceneLike,
    voxel: float = 0.02,
    bounds: np.ndarray | Sequence[Sequence[float]] | None = None,
    layout: GridLayout | None = None,
) -> OccupancyGrid:
    """Solid occupancy of a scene (method: module docstring).

    Args:
        scene: a path (see :func:`~sceneadapt.scene.mesh.load_scene`), ``Trimesh``, ``trimesh.Scene``
            or list of parts, in world coordinates (Y-up, metres).
        voxel: cell size in metres (cubic cells).
        bounds: ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]``; default: the scene's bounds plus one voxel.
        layout: an exact sample layout instead (e.g. :data:`TRUMANS_LAYOUT`); overrides voxel/bounds.

    Returns:
        :class:`OccupancyGrid` (x, y, z).
    """
    where = str(scene) if isinstance(scene, (str, os.PathLike)) else "<scene>"
    parts = as_parts(scene)
    if layout is None:
        if bounds is None:
            b = scene_bounds(parts)
            bounds = np.stack([b[0] - voxel, b[1] + voxel])
        b = np.asarray(bounds, dtype=np.float64)
        extent = b[1] - b[0] if b.shape == (2, 3) else np.zeros(3)
        cells = float(np.prod(np.maximum(np.ceil(extent / voxel), 1))) if voxel > 0 else 0.0
        check_limit(where, cells, "SCENEADAPT_MAX_GRID_CELLS",
                    f"a {' x '.join(f'{e:.3g}' for e in extent)} m scene at {voxel:g} m voxels")
        layout = GridLayout.from_bounds(bounds, voxel)
    check_limit(where, float(np.prod(layout.shape)), "SCENEADAPT_MAX_GRID_CELLS", f"grid {layout.shape}")
    shape = np.asarray(layout.shape)
    occ = np.zeros(layout.shape, dtype=bool)
    surface = np.zeros(layout.shape, dtype=bool)
    o, h = np.asarray(layout.origin), np.asarray(layout.spacing)
    any_in_bounds, shell_only = False, []
    for p_idx, part in enumerate(parts):
        tris, labels = _component_labels(part)
        crossings = [_axis_crossings(tris, layout, axis) for axis in range(3)]
        part_in = False
        n_comp = int(labels.max()) + 1
        groups: list[tuple[np.ndarray, list[dict[str, np.ndarray]]]] = [(tris.reshape(-1, 3), crossings)]
        if n_comp > 1:
            # Sort triangles and crossings by component once, then slice (O(n log n), not O(n * comps)).
            tri_order = np.argsort(labels, kind="stable")
            tri_starts = np.searchsorted(labels[tri_order], np.arange(n_comp + 1))
            sorted_cross, cross_starts = [], []
            for cr in crossings:
                comp = labels[cr["tri"]]
                order = np.argsort(comp, kind="stable")
                sorted_cross.append(_select(cr, order))
                cross_starts.append(np.searchsorted(comp[order], np.arange(n_comp + 1)))
            for c in range(n_comp):
                comp_tris = tris[tri_order[tri_starts[c] : tri_starts[c + 1]]]
                comp_cross = [{k: a[st[c] : st[c + 1]] for k, a in cr.items()} for cr, st in zip(sorted_cross, cross_starts)]
                groups.append((comp_tris.reshape(-1, 3), comp_cross))
        for pts, cross in groups:
            if min(len(cr["s"]) for cr in cross) == 0:
                continue  # some axis never meets this mesh: no voxel centre can be enclosed
            lo, hi = _index_box(pts, layout)
            inside = _inside_box(cross, layout, lo, hi)
            if inside.any():
                part_in = True
                box = tuple(slice(a, b + 1) for a, b in zip(lo, hi))
                occ[box] |= inside
        # Surface voxels (module docstring, step 3): nearest sample to every crossing ...
        for axis, cr in enumerate(crossings):
            u, v = (axis + 1) % 3, (axis + 2) % 3
            k = np.rint((cr["s"] - o[axis]) / h[axis]).astype(np.int64)
            ok = (k >= 0) & (k < shape[axis])
            idx = [None, None, None]
            idx[axis], idx[u], idx[v] = k[ok], cr["iu"][ok], cr["iv"][ok]
            surface[tuple(idx)] = True
        # ... and to the vertices of triangles that no grid line meets (smaller than a voxel).
        met = np.zeros(len(tris), dtype=bool)
        for cr in crossings:
            met[cr["tri"]] = True
        small = tris[~met].reshape(-1, 3)
        if len(small):
            k = np.rint((small - o) / h).astype(np.int64)
            ok = ((k >= 0) & (k < shape)).all(1)
            surface[k[ok, 0], k[ok, 1], k[ok, 2]] = True
        in_bounds = bool(((part.bounds[1] >= o - h / 2) & (part.bounds[0] <= o + (shape - 0.5) * h)).all())
        any_in_bounds |= in_bounds
        thick = (part.extents > 2 * h).all()
        if in_bounds and thick and not part_in:
            shell_only.append(p_idx)
    if not any_in_bounds:
        raise InputError(where, f"the scene (bounds {scene_bounds(parts).round(3).tolist()}) lies outside the grid {layout.sample_bounds.round(3).tolist()}")
    if not occ.any():
        warnings.warn("voxelize: no voxel centre is enclosed by any part; the occupancy is the surface layer only", UserWarning, stacklevel=2)
    elif shell_only:
        warnings.warn(
            f"voxelize: parts {shell_only} enclose no voxel centre (open or inward-facing shells?); they are a surface layer only",
            UserWarning,
            stacklevel=2,
        )
    # Thin geometry only where it is not next to a filled interior (keeps solids unbiased).
    near_solid = ndimage.binary_dilation(occ, structure=ndimage.generate_binary_structure(3, 1))
    occ |= surface & ~near_solid
    return OccupancyGrid.from_layout(occ, layout)
