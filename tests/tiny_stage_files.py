"""Untrained tiny stage files for tests of generation plumbing (file sets, APIs), not of quality."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import trimesh

from sceneadapt.adapters import SceneCoConfig
from sceneadapt.backbones import MDMConfig
from sceneadapt.diffusion import DiffusionConfig
from sceneadapt.scene import VoxelViTConfig
from sceneadapt.stages import Inbetweening, SceneAware, TextToMotion, load_stage
from sceneadapt.stages.checkpoint import write_checkpoint

# the tiny stage every plumbing test builds: one config per part, as a recipe gives them
TINY = dict(text_encoder="hash:16", backbone=MDMConfig(latent_dim=32, num_layers=2, num_heads=2, ff_size=64),
            diffusion=DiffusionConfig(steps=20))
TINY_VIT = dict(vit=VoxelViTConfig(width=32, depth=1, heads=2), sceneco=SceneCoConfig(heads=2))


def write_stage0(path: Path, seed: int = 0) -> Path:
    torch.manual_seed(seed)
    return write_checkpoint(TextToMotion(**TINY), path)


def write_stage2(stage0: Path, path: Path, seed: int = 0) -> Path:
    torch.manual_seed(seed)
    return SceneAware(base_ckpt=str(stage0), **TINY_VIT).save_adapter_file(path)


def tiny_stages(root: Path) -> dict:
    """Stage 0 (reloaded from its file), CaKey and LoRA Stage 1 and a Stage 2 on the CaKey file, untrained,
    in eval mode: ``{"stage0", "cakey", "lora", "stage2"}``."""
    s0 = write_stage0(root / "stage0.ckpt")
    torch.manual_seed(3)
    cakey = Inbetweening(base_ckpt=str(s0)).eval()
    lora = Inbetweening(base_ckpt=str(s0), adapter="lora").eval()
    adapters = cakey.save_adapter_file(root / "stage1.safetensors")
    torch.manual_seed(4)
    s2 = SceneAware(base_ckpt=str(s0), adapters=str(adapters), **TINY_VIT).eval()
    return {"stage0": load_stage(s0, TextToMotion), "cakey": cakey, "lora": lora, "stage2": s2}


def write_room(path: Path) -> Path:
    """A 4 m x 4 m floor slab with one 0.6 m box (a table) at (1, 0.4, 1)."""
    floor = trimesh.creation.box((4.0, 0.05, 4.0), trimesh.transformations.translation_matrix((0, -0.025, 0)))
    table = trimesh.creation.box((0.6, 0.8, 0.6), trimesh.transformations.translation_matrix((1.0, 0.4, 1.0)))
    trimesh.Scene([floor, table]).export(str(path))
    return path


def finite(a: np.ndarray) -> bool:
    return bool(np.isfinite(a).all())
