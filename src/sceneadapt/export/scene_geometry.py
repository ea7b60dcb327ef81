"""A scene as the exporters draw it: an occupancy footprint (videos, the viewer) or a surface mesh (GLB).

A scene is an :class:`~sceneadapt.scene.OccupancyGrid` (TRUMANS ``Scene/`` grids, voxelised
meshes) or anything :func:`sceneadapt.scene.as_parts` accepts (a mesh file path, ``Trimesh``,
``trimesh.Scene``, list of parts; world frame, Y up, metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from sceneadapt.errors import InputError
from sceneadapt.scene import OccupancyGrid, as_parts, voxelize

FOOTPRINT_CELL = 0.1  # metres: the footprint's cell size
_FOOTPRINT_VOXEL = 0.05  # metres: meshes are voxelised this finely for their footprint
_FLOOR_CEILING = (0.05, 2.2)  # occupied samples between these heights are obstacles


@dataclass
class Footprint:
    """Obstacle columns on the floor: cell ``n`` spans ``[x0[n], x0[n] + cell] × [z0[n], z0[n] + cell]``
    and the obstacle's top is at ``height[n]`` metres. All arrays (N,)."""

    x0: np.ndarray
    z0: np.ndarray
    height: np.ndarray
    cell: float

    def quads(self) -> np.ndarray:
        """(N, 4, 3) floor quads (y = 0), corners counter-clockwise seen from above."""
        x0, z0, c = self.x0, self.z0, self.cell
        zero = np.zeros_like(x0)
        corners = ((x0, zero, z0), (x0 + c, zero, z0), (x0 + c, zero, z0 + c), (x0, zero, z0 + c))
        return np.stack([np.stack(k, -1) for k in corners], axis=1)


def as_grid(scene: object) -> OccupancyGrid:
    """An OccupancyGrid as is; a mesh-like scene voxelised at 5 cm."""
    if isinstance(scene, OccupancyGrid):
        return scene
    return voxelize(as_parts(scene), voxel=_FOOTPRINT_VOXEL)


def footprint(scene: object, cell: float = FOOTPRINT_CELL) -> Footprint | None:
    """The scene's obstacle footprint pooled to ~``cell`` metres (None: no obstacle in the band
    between the floor slab and the ceiling)."""
    grid = as_grid(scene)
    occ, origin, spacing = grid.occupancy, grid.origin, grid.spacing
    ys = origin[1] + np.arange(occ.shape[1]) * spacing[1]
    band = (ys > _FLOOR_CEILING[0]) & (ys < _FLOOR_CEILING[1])
    col = occ[:, band, :]
    if col.size == 0:
        return None
    top = col.shape[1] - 1 - np.argmax(col[:, ::-1, :], axis=1)  # highest occupied sample per column
    height = np.where(col.any(1), ys[band][top], 0.0)
    sx, sz = (max(1, int(round(cell / spacing[a]))) for a in (0, 2))
    nx, nz = -(-occ.shape[0] // sx), -(-occ.shape[2] // sz)
    padded = np.zeros((nx * sx, nz * sz))
    padded[: occ.shape[0], : occ.shape[2]] = height
    pooled = padded.reshape(nx, sx, nz, sz).max(axis=(1, 3))
    ii, kk = np.nonzero(pooled > 0)
    if ii.size == 0:
        return None
    return Footprint(
        x0=origin[0] - 0.5 * spacing[0] + ii * sx * spacing[0],
        z0=origin[2] - 0.5 * spacing[2] + kk * sz * spacing[2],
        height=pooled[ii, kk],
        cell=float(sx * spacing[0]),
    )


def surface_mesh(scene: object, cell: float = 0.06) -> trimesh.Trimesh:
    """The scene as one triangle mesh: a mesh-like scene's parts merged, or an occupancy grid's
    exposed voxel faces after max-pooling to ~``cell`` metres (a blocky but faithful surface)."""
    if not isinstance(scene, OccupancyGrid):
        return trimesh.util.concatenate(as_parts(scene))
    step = np.maximum(1, np.round(cell / scene.spacing).astype(int))
    shape = -(-np.asarray(scene.shape) // step)
    padded = np.zeros(shape * step, dtype=bool)
    padded[tuple(slice(0, s) for s in scene.shape)] = scene.occupancy
    occ = padded.reshape(shape[0], step[0], shape[1], step[1], shape[2], step[2]).any(axis=(1, 3, 5))
    if not occ.any():
        raise InputError(None, "the scene's occupancy grid is empty (nothing to export)")
    size = step * scene.spacing
    lo = scene.origin - 0.5 * scene.spacing  # corner of cell (0, 0, 0)
    occ_p = np.pad(occ, 1)
    verts, faces = [], []
    for axis in range(3):
        for side in (-1, 1):
            nb = np.roll(occ_p, -side, axis=axis)  # the neighbour on that side
            ijk = np.argwhere((occ_p & ~nb)[1:-1, 1:-1, 1:-1])  # cells with an exposed face there
            if ijk.size == 0:
                continue
            u, v = [a for a in range(3) if a != axis]
            base = ijk.astype(np.float64)
            base[:, axis] += (side + 1) / 2
            corners = np.repeat(base[:, None], 4, axis=1)
            corners[:, 1, u] += 1
            corners[:, 2, u] += 1
            corners[:, 2, v] += 1
            corners[:, 3, v] += 1
            quad = lo + corners * size  # (N, 4, 3)
            n0 = sum(len(x) for x in verts)
            idx = n0 + 4 * np.arange(len(ijk))[:, None]
            # winding so that the normal points along `side` on `axis` (outward)
            keep = (side > 0) == ((v - u) % 3 == 1)  # (0, 1, 2) already faces outward
            order = np.array([[0, 1, 2], [0, 2, 3]]) if keep else np.array([[0, 2, 1], [0, 3, 2]])
            faces.append((idx[:, None, :] + order[None]).reshape(-1, 3))
            verts.append(quad.reshape(-1, 3))
    return trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)


def colliding_joints(joints: np.ndarray, scene: object, delta: float | None = None) -> np.ndarray:
    """(T, 22, 3) world joints -> (T, 22) bool: joint ``v`` collides at frame ``t`` iff its signed
    distance is below ``-delta`` (the paper's JCR rule, δ = 2 cm; :mod:`sceneadapt.metrics.scene`).

    ``scene``: an :class:`~sceneadapt.scene.SDFGrid`, an OccupancyGrid, or mesh-like (voxelised at
    2 cm, the evaluation's resolution).
    """
    import torch

    from sceneadapt.metrics.scene import DEFAULT_DELTA, joint_signed_distance
    from sceneadapt.scene import SDFGrid

    if isinstance(scene, SDFGrid):
        sdf = scene
    elif isinstance(scene, OccupancyGrid):  # a TRUMANS Scene/ grid: solid beyond its x/z faces
        sdf = SDFGrid.from_occupancy(scene, "solid")
    else:
        sdf = SDFGrid.from_occupancy(voxelize(as_parts(scene), voxel=0.02))
    d = joint_signed_distance(torch.as_tensor(np.asarray(joints), dtype=torch.float32)[None].to(sdf.device), sdf)[0]
    return (d < -(DEFAULT_DELTA if delta is None else delta)).cpu().numpy()
