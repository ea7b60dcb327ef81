"""sceneadapt.scene: scene meshes, solid occupancy, signed distance grids, canonical local grids."""

from sceneadapt.scene.local import (
    DEFAULT_EXTENT,
    DEFAULT_SHAPE,
    LEGACY_GRID,
    LocalGridSpec,
    heading_from_direction,
    local_cell_centres,
    local_grid,
    to_canonical,
    to_world,
)
from sceneadapt.scene.mesh import SUPPORTED_SUFFIXES, as_parts, load_scene, scene_bounds
from sceneadapt.scene.sdf import SDFGrid
from sceneadapt.scene.vit import VoxelViT, VoxelViTConfig
from sceneadapt.scene.voxel import TRUMANS_LAYOUT, GridLayout, OccupancyGrid, voxelize

__all__ = [
    "DEFAULT_EXTENT",
    "DEFAULT_SHAPE",
    "LEGACY_GRID",
    "LocalGridSpec",
    "SUPPORTED_SUFFIXES",
    "TRUMANS_LAYOUT",
    "VoxelViT",
    "VoxelViTConfig",
    "GridLayout",
    "OccupancyGrid",
    "SDFGrid",
    "as_parts",
    "heading_from_direction",
    "load_scene",
    "local_cell_centres",
    "local_grid",
    "scene_bounds",
    "to_canonical",
    "to_world",
    "voxelize",
]
