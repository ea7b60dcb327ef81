"""benchmarks/bench_train_step.py: the per-stage step benchmark builds its stages from the demo recipes
(so its table follows them) and each stage's step runs."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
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


def test_the_flop_counter_counts_cpu_attention():
    """torch's counter has no formula for the CPU flash-attention kernel (pytorch/pytorch#195460): without
    ours, attention counted 0 FLOPs and every GFLOP/s of the benchmarks left out a fifth of a step's work."""
    from bench_denoiser import flop_counter
    from torch.utils.flop_counter import sdpa_flop_count

    q, k, v = (torch.randn(2, 4, 9, 8, requires_grad=True) for _ in range(3))
    forward = sdpa_flop_count(q.shape, k.shape, v.shape)
    assert forward == 2 * (2 * 2 * 4 * 9 * 9 * 8)  # QK^T and PV, 2 FLOPs a multiply-add
    with flop_counter() as counter:
        out = torch.nn.functional.scaled_dot_product_attention(q, k, v)
    assert counter.get_total_flops() == forward
    with flop_counter() as counter:
        out.sum().backward()
    assert counter.get_total_flops() == 5 * forward // 2  # the scores recomputed, then four products


def test_the_kernel_split_accounts_for_a_whole_step(tmp_path):
    torch.manual_seed(0)
    module, batch, _ = B.build(tmp_path, None, frames=8)["Stage 0 (MDM)"]
    forward, backward, optimise = B.step_fns(module, batch, None)
    with B.flop_counter() as counter:
        forward()
        backward()
    optimise()
    counts = counter.get_flop_counts()["Global"]
    split = B.kernel_split(lambda: (forward(), backward(), optimise()), counts, reps=1)
    assert set(split) == {"products", "attention", "other"}
    assert 1e9 * (split["products"][0] + split["attention"][0]) == pytest.approx(sum(counts.values()))
    assert split["attention"][0] > 0 and split["other"][0] == 0
    assert all(ms > 0 for _, ms in split.values())
