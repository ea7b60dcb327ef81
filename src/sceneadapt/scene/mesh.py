"""Scene mesh loading: one file (.obj/.ply/.glb/.gltf/.off) -> a list of world-frame, Y-up parts.

A scene file often holds many geometries (OBJ objects/groups, glTF nodes) placed by transforms.
They are flattened here into plain ``trimesh.Trimesh`` parts, each in the scene's world frame, and
kept *apart*: overlapping parts are common (a pillow on a bed, a chair pushed into a table) and the
inside test of :func:`sceneadapt.scene.voxel.voxelize` is done per part, so overlaps are a union
rather than the parity cancellation a merged mesh would give.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence, Union

import numpy as np
import trimesh

from sceneadapt.errors import InputError

SUPPORTED_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".off")

# Z-up source -> Y-up: rotate -90 degrees about +X, so (x, y, z) -> (x, z, -y) (docs/facts.md §4.1:
# TRUMANS is Y-up; Blender/3ds Max exports are usually Z-up).
Z_UP_TO_Y_UP = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)

SceneLike = Union[str, os.PathLike, trimesh.Trimesh, trimesh.Scene, Sequence[trimesh.Trimesh]]


def _check_part(mesh: trimesh.Trimesh, where: str | os.PathLike, name: str) -> None:
    label = f"part {name!r}" if name else "mesh"
    if len(mesh.vertices) == 0:
        raise InputError(where, f"{label} has no vertices (empty mesh)")
    if len(mesh.faces) == 0:
        raise InputError(where, f"{label} has no faces (a point cloud is not a scene mesh)")
    if not np.isfinite(mesh.vertices).all():
        bad = int((~np.isfinite(mesh.vertices)).any(axis=1).sum())
        raise InputError(where, f"{label} has {bad} vertices with NaN/inf coordinates")


def load_scene(path: str | os.PathLike, z_up: bool = False) -> list[trimesh.Trimesh]:
    """Read a scene mesh file into world-frame, Y-up parts (one per geometry instance).

    Args:
        path: ``.obj``, ``.ply``, ``.glb``/``.gltf`` or ``.off`` file.
        z_up: the file is Z-up (rotated to Y-up by ``(x, y, z) -> (x, z, -y)``).

    Returns:
        Non-empty list of ``trimesh.Trimesh`` (float64 vertices, metres), transforms applied.

    Raises:
        InputError: missing/unreadable file, unsupported type, empty scene, a part with no faces
            or with NaN/inf vertices.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise InputError(path, f"unsupported scene file type {suffix or '(none)'!r}; expected one of {', '.join(SUPPORTED_SUFFIXES)}")
    if not path.is_file():
        raise InputError(path, "file not found")
    if suffix in (".obj", ".off"):  # text formats: trimesh would guess an encoding for other bytes
        try:
            path.read_bytes().decode("utf-8")
        except UnicodeDecodeError as e:
            raise InputError(path, f"not a text {suffix[1:].upper()} file (byte {e.start} is not UTF-8 text)") from None
    try:
        # process=False: keep the file's faces exactly (merging/removing happens per part below,
        # after the NaN check, so a corrupt file is reported instead of silently cleaned).
        loaded = trimesh.load(path, force="scene", process=False)
    except Exception as e:  # trimesh raises many types for malformed files
        raise InputError(path, f"cannot read as a mesh ({type(e).__name__}: {e})") from None
    parts = as_parts(loaded, where=path)
    if z_up:
        for part in parts:
            part.apply_transform(Z_UP_TO_Y_UP)
    return parts


def as_parts(scene: SceneLike, where: str | os.PathLike | None = None) -> list[trimesh.Trimesh]:
    """Normalise anything scene-like (a path, a ``Trimesh``, a ``trimesh.Scene``, a list of meshes)
    to a list of validated world-frame ``Trimesh`` parts (copies; the input is not modified)."""
    if isinstance(scene, (str, os.PathLike)):
        return load_scene(scene)
    where = where if where is not None else "<scene>"
    if isinstance(scene, trimesh.Trimesh):
        meshes = [("", scene.copy())]
    elif isinstance(scene, trimesh.Scene):
        meshes, faceless = [], []
        # graph.nodes_geometry: every node that instances a geometry; flattened by hand so that
        # each instance stays its own part.
        for node in scene.graph.nodes_geometry:
            transform, geom_name = scene.graph[node]
            geom = scene.geometry[geom_name]
            if not isinstance(geom, trimesh.Trimesh):
                faceless.append(str(node))  # point clouds, lines: not geometry a body can hit
                continue
            mesh = geom.copy()
            mesh.apply_transform(transform)
            meshes.append((str(node), mesh))
        if not meshes and faceless:
            raise InputError(where, f"part {faceless[0]!r} has no faces (a point cloud or lines is not a scene mesh)")
    elif isinstance(scene, Sequence) and all(isinstance(m, trimesh.Trimesh) for m in scene):
        meshes = [(f"#{i}", m.copy()) for i, m in enumerate(scene)]
    else:
        raise InputError(where, f"not a scene: expected a path, Trimesh, trimesh.Scene or list of Trimesh, got {type(scene).__name__}")
    if not meshes:
        raise InputError(where, "scene holds no meshes (empty file)")
    for name, mesh in meshes:
        _check_part(mesh, where, name)
    for _, mesh in meshes:
        # Remove unused/degenerate faces only now that the data is known finite.
        mesh.remove_unreferenced_vertices()
        mesh.update_faces(mesh.nondegenerate_faces())
    meshes = [(n, m) for n, m in meshes if len(m.faces) > 0]
    if not meshes:
        raise InputError(where, "every face of the scene is degenerate (zero area)")
    return [m for _, m in meshes]


def scene_bounds(parts: Sequence[trimesh.Trimesh]) -> np.ndarray:
    """Axis-aligned bounds of all parts, ``(2, 3)`` array ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]``."""
    lo = np.min([p.bounds[0] for p in parts], axis=0)
    hi = np.max([p.bounds[1] for p in parts], axis=0)
    return np.stack([lo, hi])
