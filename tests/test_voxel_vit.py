"""VoxelViT: the paper's sizes (24³, patch 6 -> 64 patches, width 512, 4 layers, 4 heads), TSDF input,
gradients, config round trip, wrong grid shape."""

from __future__ import annotations

import pytest
import torch

from sceneadapt.errors import InputError
from sceneadapt.scene.vit import VoxelViT

torch.set_num_threads(2)


def test_paper_sizes_and_outputs():
    torch.manual_seed(0)
    vit = VoxelViT().eval()
    assert vit.num_patches == 64 and vit.width == 512 and len(vit.encoder.layers) == 4
    assert vit.encoder.layers[0].self_attn.num_heads == 4
    assert vit.patch_embed.kernel_size == (6, 6, 6) and vit.pos_embed.shape == (1, 65, 512)
    grid = (torch.rand(2, 1, 24, 24, 24) > 0.7).float()
    with torch.no_grad():
        patches, cls = vit(grid)
        again = vit(grid.bool())  # a bool occupancy grid is accepted as is
    assert patches.shape == (2, 64, 512) and cls.shape == (2, 512)
    assert torch.equal(again[0], patches) and torch.isfinite(patches).all()
    assert not torch.allclose(patches[0], patches[1])  # different scenes, different tokens


def test_tsdf_and_channels_and_gradients():
    vit = VoxelViT(width=32, depth=1, heads=2)
    tsdf = torch.randn(2, 1, 24, 24, 24).clamp(-1, 1)  # truncated signed distances, one float channel
    patches, cls = vit(tsdf)
    (patches.sum() + cls.sum()).backward()
    assert all(p.grad is not None for p in vit.parameters())
    two = VoxelViT(grid_size=12, patch_size=4, in_channels=2, width=32, depth=1, heads=2)
    assert two(torch.rand(1, 2, 12, 12, 12))[0].shape == (1, 27, 32)
    rebuilt = VoxelViT.from_config(two.to_config())
    assert rebuilt.to_config() == two.to_config()


def test_wrong_grid_shape():
    vit = VoxelViT(width=32, depth=1, heads=2)
    with pytest.raises(InputError, match=r"scene: expected a scene grid \(B, 1, 24, 24, 24\) for the encoder, got \(2, 1, 32, 32, 32\)"):
        vit(torch.zeros(2, 1, 32, 32, 32))
    with pytest.raises(InputError, match=r"got \(1, 24, 24, 24\)"):
        vit(torch.zeros(1, 24, 24, 24))
    with pytest.raises(ValueError, match="must divide"):
        VoxelViT(grid_size=24, patch_size=5)
