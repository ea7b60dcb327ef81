"""benchmarks/bench_train_step.py: the per-stage step benchmark builds its stages from the demo recipes
(so its table follows them) and each stage's step runs."""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import bench_train_step as B  # noqa: E402


def test_stages_take_the_demo_recipes_sizes(tmp_path):
    torch.manual_seed(0)
    stages = B.build(tmp_path, None, frames=8)
    s0 = OmegaConf.load(ROOT / "recipes" / "demo" / "stage0_t2m.yaml")
    s2 = OmegaConf.load(ROOT / "recipes" / "demo" / "stage2_sceneco.yaml")
    (m0, b0, size0), (m1, b1, _), (m2, b2, _) = stages.values()
    net = s0.model.init_args.backbone
    assert (m0.backbone_config.latent_dim, m0.backbone_config.num_layers) == (net.latent_dim, net.num_layers)
    assert m0.parameterisation.kind == s0.model.init_args.diffusion.parameterisation
    assert b0["motion"].shape == (s0.data.init_args.batch_size, 8, 263)
    assert f"{net.latent_dim}-d x {net.num_layers}" in size0
    assert b2["scene"]["scene"].shape[-1] == s2.model.init_args.vit.grid_size
    assert b2["scene"]["motion"].shape[0] == s2.data.init_args.scene_batch_size
    for module, batch, _ in stages.values():
        forward, backward, optimise = B.step_fns(module, batch, None)
        forward()
        backward()
        optimise()
