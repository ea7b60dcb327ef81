"""Scene encoders: the contract Stage 2 reads a room through, and the registry of encoders by name.

A scene encoder turns the local grid around a clip (:class:`~sceneadapt.scene.LocalGridSpec`, built in
the clip's canonical frame) into the tokens SceneCo attends to (paper §"Scene Representation")::

    grid (B, in_channels, G, G, G) float  ->  (patch tokens (B, num_patches, width), class token (B, width))

Occupancy is 1 inside an obstacle and 0 in free space (a TSDF grid: signed metres, one channel). An
encoder is a module class built as ``module_cls(config)`` from a frozen config dataclass
(:class:`~sceneadapt.config.Config`) that has a ``grid_size`` field and a ``local_grid`` field (a
``LocalGridSpec.to_dict()`` or None; the stage fills it from its ``grid_extent``); the module has

- ``in_channels``, ``grid_size``, ``width`` (= SceneCo's ``scene_dim``), ``num_patches``, ``grid_spec``;
- ``to_config() -> dict`` (what an adapter file stores) and ``forward`` as above;
- optionally ``patch_layout`` (``{"patches": [nx, ny, nz], "extent": ...}``: tokens laid out as a regular
  patch grid, x slowest), which SceneCo's ``query_position="root"`` needs.

:func:`register_scene_encoder` adds one (a name, its config class, its module class); adapter files name
the encoder they hold by its registered name and the module that registers it, so a file of an encoder
defined outside sceneadapt loads wherever that module is importable. :class:`~sceneadapt.scene.VoxelViT`
is registered as ``"VoxelViT"``, the default.
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from torch import Tensor, nn

from sceneadapt.config import Config
from sceneadapt.errors import InputError
from sceneadapt.scene.local import LocalGridSpec
from sceneadapt.scene.vit import VoxelViT, VoxelViTConfig

DEFAULT_SCENE_ENCODER = "VoxelViT"


@runtime_checkable
class SceneEncoder(Protocol):
    """What Stage 2 reads of its scene encoder (module docstring)."""

    in_channels: int
    grid_size: int
    width: int
    num_patches: int
    grid_spec: LocalGridSpec

    def to_config(self) -> dict[str, Any]: ...

    def __call__(self, grid: Tensor) -> tuple[Tensor, Tensor]: ...


@dataclass(frozen=True)
class SceneEncoderEntry:
    """A registered encoder: its name, config dataclass and module class (``module`` registers it)."""

    name: str
    config_cls: type[Config]
    module_cls: type[nn.Module]

    @property
    def module(self) -> str:
        return self.module_cls.__module__

    def saved_config(self, config: dict[str, Any]) -> Config:
        """The config of a saved ``to_config()`` (the module class's ``saved_config`` when it reads older files)."""
        read = getattr(self.module_cls, "saved_config", None)
        return read(config) if callable(read) else self.config_cls.from_dict(dict(config))


SCENE_ENCODERS: dict[str, SceneEncoderEntry] = {}


def register_scene_encoder(name: str, config_cls: type[Config], module_cls: type[nn.Module]) -> None:
    """Register a scene encoder under ``name`` (a second registration of the same classes is a no-op)."""
    if not (dataclasses.is_dataclass(config_cls) and issubclass(config_cls, Config)):
        raise TypeError(f"scene encoder {name!r}: config class must be a sceneadapt Config dataclass")
    fields = {f.name for f in dataclasses.fields(config_cls)}
    if not {"grid_size", "local_grid"} <= fields:
        raise TypeError(f"scene encoder {name!r}: {config_cls.__name__} needs 'grid_size' and 'local_grid' fields")
    entry = SceneEncoderEntry(name, config_cls, module_cls)
    if SCENE_ENCODERS.get(name, entry) != entry:
        raise ValueError(f"scene encoder {name!r} is already registered to {SCENE_ENCODERS[name].module_cls.__name__}")
    SCENE_ENCODERS[name] = entry


def unregister_scene_encoder(name: str) -> None:
    if name == DEFAULT_SCENE_ENCODER:
        raise ValueError(f"{name!r} is the default scene encoder")
    SCENE_ENCODERS.pop(name, None)


def registered_scene_encoders() -> list[str]:
    return sorted(SCENE_ENCODERS)


def get_scene_encoder(name: str, where: str, module: str | None = None) -> SceneEncoderEntry:
    """The encoder registered as ``name``; ``module`` (the module that registers it) is imported first
    when the name is not yet known."""
    if name not in SCENE_ENCODERS and module:
        try:
            importlib.import_module(module)
        except ImportError as e:
            raise InputError(where, f"scene encoder {name!r} is registered by {module!r}, which cannot be imported ({e})") from None
    if name not in SCENE_ENCODERS:
        raise InputError(where, f"unknown scene encoder {name!r} (registered: {registered_scene_encoders()})")
    return SCENE_ENCODERS[name]


def scene_encoder_entry(module: nn.Module) -> SceneEncoderEntry | None:
    """The registry entry of an encoder instance (None: a class nobody registered)."""
    return next((e for e in SCENE_ENCODERS.values() if type(module) is e.module_cls), None)


def with_grid_extent(config: Config, grid_extent: list[float] | None) -> Config:
    """``config`` with its ``local_grid`` set from a stage's ``grid_extent`` (a ``local_grid`` given as
    well must be the same grid)."""
    if grid_extent is None:
        return config
    grid = LocalGridSpec.from_flat_extent(grid_extent, shape=(config.grid_size,) * 3)
    if config.local_grid is not None and LocalGridSpec.from_dict(config.local_grid) != grid:
        raise InputError("grid_extent", f"{list(grid_extent)} is not the encoder's local_grid {config.local_grid}: "
                                        "give one of them")
    return dataclasses.replace(config, local_grid=grid.to_dict())


def build_scene_encoder(choice: dict[str, Any] | None, vit: Any, grid_extent: list[float] | None) -> nn.Module:
    """Stage 2's encoder: ``choice`` ``{"name": <registered>, "config": {...}, "module": <optional>}``, or
    None for the voxel ViT of config ``vit``; the grid from ``grid_extent``. Checked against the contract."""
    if choice is None:
        entry, config = SCENE_ENCODERS[DEFAULT_SCENE_ENCODER], VoxelViTConfig.coerce(vit, "vit")
    else:
        if not isinstance(choice, dict) or "name" not in choice or set(choice) - {"name", "config", "module"}:
            raise InputError("scene_encoder", f"must be {{name, config, module}} (name: one of "
                                              f"{registered_scene_encoders()}), got {choice!r}")
        if VoxelViTConfig.coerce(vit, "vit") != VoxelViTConfig():
            raise InputError("vit", "is the voxel ViT's config; with scene_encoder set, give the encoder's own config there")
        entry = get_scene_encoder(str(choice["name"]), "scene_encoder.name", choice.get("module"))
        config = entry.config_cls.coerce(choice.get("config"), f"scene_encoder.config ({entry.name})")
    encoder = entry.module_cls(with_grid_extent(config, grid_extent))
    missing = [a for a in ("in_channels", "grid_size", "width", "num_patches", "grid_spec", "to_config")
               if not hasattr(encoder, a)]
    if missing:
        raise InputError(f"scene_encoder {entry.name}", f"is not a scene encoder: it lacks {missing} (scene/encoders.py)")
    return encoder


register_scene_encoder(DEFAULT_SCENE_ENCODER, VoxelViTConfig, VoxelViT)
