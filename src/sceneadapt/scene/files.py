"""The one loader of scene files given on a command line or to the pipeline: a mesh
(``.obj/.ply/.glb/.gltf/.off``) or a TRUMANS ``Scene/`` occupancy grid (``.npy``).

:func:`read_scene_file` gives what the file holds (mesh parts, or the grid), for export and viewing;
:func:`scene_grids` gives what sampling and the metrics need, an occupancy grid and its SDF.
"""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

import trimesh

from sceneadapt.errors import InputError
from sceneadapt.scene.mesh import load_scene
from sceneadapt.scene.sdf import SDFGrid
from sceneadapt.scene.voxel import OccupancyGrid, voxelize

MESH_VOXEL = 0.02  # m; the metrics' resolution (paper §4.1: JCR at δ = 2 cm)


def read_scene_file(path: str | os.PathLike, z_up: bool = False) -> OccupancyGrid | list[trimesh.Trimesh]:
    """A ``.npy`` -> its :class:`OccupancyGrid`; a mesh file -> its world-frame, Y-up parts."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "scene file not found")
    if path.suffix.lower() == ".npy":
        return OccupancyGrid.load(path)
    return load_scene(path, z_up=z_up)


def scene_grids(path: str | os.PathLike, z_up: bool = False) -> tuple[OccupancyGrid, SDFGrid]:
    """A scene file -> ``(OccupancyGrid, SDFGrid)``: a mesh is voxelised at 2 cm (space beyond its bounds is
    free), a .npy is a TRUMANS grid (beyond its x/z faces is solid, as TRUMANS' loader has it)."""
    path = Path(path)
    if path.suffix.lower() == ".npy":
        grid = read_scene_file(path)
        return grid, SDFGrid.from_occupancy(grid, "solid")
    parts = read_scene_file(path, z_up)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            grid = voxelize(parts, voxel=MESH_VOXEL)
        for w in caught:  # an open or one-sided mesh is usable (its surface layer): say so in one line
            print(f"sceneadapt: warning: {path}: {w.message}", file=sys.stderr)
    except InputError as e:  # voxelize sees parts, not the file: name the file
        if e.where != "<scene>":
            raise
        raise InputError(path, e.fault) from None
    return grid, SDFGrid.from_occupancy(grid)
