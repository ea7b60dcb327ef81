"""A second scene encoder for the extension tests: a 3-D convolution pooled to a few tokens (not a ViT),
registered beside the voxel ViT in this one file."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from torch import Tensor, nn

from sceneadapt.config import Config
from sceneadapt.scene import LocalGridSpec
from sceneadapt.scene.encoders import register_scene_encoder


@dataclass(frozen=True)
class ConvGridConfig(Config):
    grid_size: int = 24
    in_channels: int = 1
    width: int = 16
    tokens_per_axis: int = 2
    local_grid: dict | None = None


class ConvGridEncoder(nn.Module):
    """``(B, C, G, G, G)`` -> Conv3d, GELU, average pool to ``n³`` cells -> tokens ``(B, n³, width)`` and
    their mean as the class token."""

    def __init__(self, config: ConvGridConfig):
        super().__init__()
        spec = LocalGridSpec.from_dict(config.local_grid) if config.local_grid else LocalGridSpec(shape=(config.grid_size,) * 3)
        self.config = dataclasses.replace(config, local_grid=spec.to_dict())
        self.grid_spec, self.grid_size, self.in_channels, self.width = spec, config.grid_size, config.in_channels, config.width
        self.num_patches = config.tokens_per_axis ** 3
        self.net = nn.Sequential(nn.Conv3d(config.in_channels, config.width, 3, stride=2, padding=1), nn.GELU(),
                                 nn.AdaptiveAvgPool3d(config.tokens_per_axis))

    def to_config(self) -> dict[str, Any]:
        return self.config.to_dict()

    def forward(self, grid: Tensor) -> tuple[Tensor, Tensor]:
        tokens = self.net(grid.float()).flatten(2).transpose(1, 2)  # (B, n³, width)
        return tokens, tokens.mean(1)


register_scene_encoder("ConvGrid", ConvGridConfig, ConvGridEncoder)
