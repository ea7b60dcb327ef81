"""``VoxelViT``: the Stage 2 scene encoder (paper §"Scene Representation", Supp. §8.C).

A 3-D ViT over a local occupancy grid: non-overlapping cubic patches (a strided ``Conv3d``, 24³ grid
with patch 6 -> 4³ = 64 patches), a learned class token and positional embeddings, then a
pre-norm transformer (width 512, 4 layers, 4 heads in the paper). It returns the patch tokens
``s = ViT(V) (B, P, d_s)`` that SceneCo attends to, and the class token (the global-vector baseline of
Table 5). A TSDF grid (float, one channel) goes through the same encoder; ``in_channels`` > 1 takes
several stacked grids.

Positional embeddings (``pos_encoding``): ``"learned"`` (the paper's ViT, the default) is a learned
``(1 + P, d_s)`` table indexed by token; ``"metric"`` gives each patch token ``W_pos code(c_p) + b_pos``,
the fixed Fourier code (:mod:`sceneadapt.scene.position`) of its patch centre ``c_p`` in canonical metres
(from the encoder's :class:`~sceneadapt.scene.LocalGridSpec`) through a learned linear map, so a token
says where it is in metres whatever the grid's extent or patch size. ``"metric"`` drops the learned
table: a per-index table carries no metric meaning, is re-learned for every extent and patch size, and
next to the code it would let the encoder learn positions the code does not name; the class token,
which has no place, keeps only its learned value.

The encoder also records the local grid it is trained on (:class:`~sceneadapt.scene.LocalGridSpec`:
extent and occupancy rule), so that sampling and evaluation build the grid the same way; a saved config
without one is an encoder of the earlier grid (:data:`~sceneadapt.scene.LEGACY_GRID`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import Tensor, nn

from sceneadapt.config import Config
from sceneadapt.errors import InputError
from sceneadapt.scene.local import LEGACY_GRID, LocalGridSpec
from sceneadapt.scene.position import code_dim, fourier_code, patch_centres

POS_ENCODINGS = ("learned", "metric")


@dataclass(frozen=True)
class VoxelViTConfig(Config):
    """The scene encoder (paper: 512-d, 4 layers, 4 heads, patch 6 on a 24³ grid -> 64 patches).

    ``in_channels``: stacked grids (1: occupancy); ``mlp_ratio``, ``dropout``: the transformer's;
    ``local_grid``: the :class:`~sceneadapt.scene.LocalGridSpec` (as its ``to_dict()``) the encoder is
    trained on; None is the default extent at ``grid_size³`` (Stage 2 fills it from its ``grid_extent``);
    ``pos_encoding``: ``"learned"`` (the paper's table, default) or ``"metric"`` (Fourier code of each patch
    centre in metres through a learned linear map; module docstring). What an adapter file stores under ``extra_modules.scene_encoder.config``."""

    grid_size: int = 24
    patch_size: int = 6
    in_channels: int = 1
    width: int = 512
    depth: int = 4
    heads: int = 4
    mlp_ratio: float = 4.0
    dropout: float = 0.0
    local_grid: dict | None = None
    pos_encoding: Literal["learned", "metric"] = "learned"

    def __post_init__(self) -> None:
        if self.pos_encoding not in POS_ENCODINGS:
            raise ValueError(f"VoxelViTConfig.pos_encoding must be one of {POS_ENCODINGS}, got {self.pos_encoding!r}")
        if min(self.grid_size, self.patch_size, self.in_channels, self.width, self.depth, self.heads) < 1:
            raise ValueError("VoxelViTConfig: grid_size, patch_size, in_channels, width, depth and heads must be >= 1")
        if self.grid_size % self.patch_size:
            raise ValueError(f"VoxelViT: patch_size {self.patch_size} must divide grid_size {self.grid_size}")
        if self.width % self.heads:
            raise ValueError(f"VoxelViT: heads {self.heads} must divide width {self.width}")

    @property
    def num_patches(self) -> int:
        return (self.grid_size // self.patch_size) ** 3

    @property
    def grid_spec(self) -> LocalGridSpec:
        spec = LocalGridSpec.from_dict(self.local_grid) if self.local_grid is not None else LocalGridSpec(shape=(self.grid_size,) * 3)
        if spec.shape != (self.grid_size,) * 3:
            raise ValueError(f"VoxelViT: local_grid shape {spec.shape} is not the {self.grid_size}³ grid the encoder takes")
        return spec

    @property
    def patch_centres(self) -> torch.Tensor:
        """``(P, 3)`` float64 canonical patch centres in metres, in token order (x slowest, z fastest)."""
        spec = self.grid_spec
        return patch_centres(spec.shape, spec.extent, self.patch_size)


class VoxelViT(nn.Module):
    """Args: config (:class:`VoxelViTConfig`; None: the paper's); keyword ``fields`` of it replace its
    values (``VoxelViT(width=32, depth=1)``)."""

    def __init__(self, config: VoxelViTConfig | None = None, **fields):
        super().__init__()
        config = dataclasses.replace(config or VoxelViTConfig(), **fields)
        spec = config.grid_spec
        self.config = dataclasses.replace(config, local_grid=spec.to_dict())  # what to_config() saves
        self.grid_spec = spec
        grid_size, patch_size, in_channels = config.grid_size, config.patch_size, config.in_channels
        width, depth, heads, mlp_ratio, dropout = config.width, config.depth, config.heads, config.mlp_ratio, config.dropout
        self.grid_size, self.in_channels, self.width = grid_size, in_channels, width
        self.num_patches = (grid_size // patch_size) ** 3
        self.patch_embed = nn.Conv3d(in_channels, width, kernel_size=patch_size, stride=patch_size)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, width))
        self.pos_embed: nn.Parameter | None = None
        self.pos_proj: nn.Linear | None = None
        if config.pos_encoding == "learned":
            self.pos_embed = nn.Parameter(torch.randn(1, 1 + self.num_patches, width) * 0.02)
        else:  # "metric": W_pos code(c_p) + b_pos; the code is a fixed function of the grid (not saved)
            self.register_buffer("patch_code", fourier_code(config.patch_centres)[None].float(), persistent=False)
            self.pos_proj = nn.Linear(code_dim(3), width)
        layer = nn.TransformerEncoderLayer(
            width, heads, int(width * mlp_ratio), dropout, activation="gelu", batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(width)

    def to_config(self) -> dict[str, Any]:
        return self.config.to_dict()

    @property
    def patch_layout(self) -> dict[str, Any]:
        """The tokens' places: a regular grid of patches over the local grid's extent, x slowest
        (what SceneCo's ``query_position="root"`` measures distances to)."""
        n = self.grid_size // self.config.patch_size
        return {"patches": [n, n, n], "extent": [list(e) for e in self.grid_spec.extent]}

    @staticmethod
    def saved_config(config: dict[str, Any]) -> VoxelViTConfig:
        """The :class:`VoxelViTConfig` of a saved :meth:`to_config`; one from before grids were recorded
        gets the legacy grid (and, having no ``pos_encoding``, the learned table it was trained with)."""
        config = dict(config)
        config.setdefault("local_grid", {**LEGACY_GRID.to_dict(), "shape": [int(config.get("grid_size", 24))] * 3})
        return VoxelViTConfig.from_dict(config)

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> "VoxelViT":
        """Rebuild from :meth:`to_config` (:meth:`saved_config`)."""
        return cls(cls.saved_config(config))

    def forward(self, grid: Tensor) -> tuple[Tensor, Tensor]:
        """(B, C, G, G, G) occupancy in {0, 1} (or TSDF) -> patch tokens (B, P, d_s), class token (B, d_s)."""
        G, C = self.grid_size, self.in_channels
        if grid.ndim != 5 or tuple(grid.shape[1:]) != (C, G, G, G):
            raise InputError("scene", f"expected a scene grid (B, {C}, {G}, {G}, {G}) for the encoder, got {tuple(grid.shape)}")
        if not grid.is_floating_point():
            grid = grid.float()
        x = self.patch_embed(grid.to(self.patch_embed.weight.dtype)).flatten(2).transpose(1, 2)  # (B, P, d)
        if self.pos_proj is not None:  # metric: (1, P, C) code of the patch centres -> (1, P, d)
            x = x + self.pos_proj(self.patch_code.to(x.dtype))
            x = torch.cat([self.cls_token.expand(x.shape[0], -1, -1).to(x.dtype), x], dim=1)
        else:
            x = torch.cat([self.cls_token.expand(x.shape[0], -1, -1), x], dim=1) + self.pos_embed
        x = self.norm(self.encoder(x))
        return x[:, 1:], x[:, 0]
