"""Noise optimisation (DNO): gradients through the sampler, the decorrelation penalty against a hand
computation, the learning-rate schedule, iteration 0 being the plain deterministic sampler's output, and
the scene loss falling on a tiny room; the config refusing bad values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tiny_stage_files import TINY

from sceneadapt.diffusion.noise_opt import (
    NoiseOptConfig,
    decorrelation_penalty,
    optimise_stage_noise,
    scene_criterion,
    start_noise,
)
from sceneadapt.diffusion.samplers import SamplingOptions
from sceneadapt.scene import OccupancyGrid, SDFGrid
from sceneadapt.stages import TextToMotion
from sceneadapt.stages.common import Conditions


@pytest.fixture(scope="module")
def model() -> TextToMotion:
    torch.manual_seed(0)
    return TextToMotion(**TINY).eval()


def _conditions(model, n: int = 2) -> Conditions:
    return Conditions(text_emb=model.encode_text(["a person walks forward"] * n))


def _room() -> SDFGrid:
    """A 4 m × 2 m × 4 m room centred on the origin with a 1.2 m block where the motion starts."""
    h = 0.1
    occ = np.zeros((40, 20, 40), dtype=bool)
    occ[14:26, 0:12, 14:26] = True  # x, z in [-0.6, 0.6] m, y in [0, 1.2] m
    return SDFGrid.from_occupancy(OccupancyGrid(occ, np.array([-2.0, 0.0, -2.0]), np.full(3, h)))


def test_gradient_flows_through_the_sampler_to_the_noise(model):
    lengths = [12, 9]
    z = start_noise((2, 12, 263), [1, 2], "cpu").requires_grad_(True)
    run = SamplingOptions(sampler="ddim", steps=3, w_t=2.5, noise=z, grad=True, progress=False)
    x = model.sample(_conditions(model), lengths, run)
    (g,) = torch.autograd.grad(x[:, :, :4].square().sum(), z)
    assert bool(torch.isfinite(g).all()) and float(g[0, :12].abs().sum()) > 0 and float(g[1, :9].abs().sum()) > 0
    assert all(p.grad is None for p in model.parameters())


def test_grad_sampling_equals_plain_sampling(model):
    lengths = [10, 7]
    plain = model.sample(_conditions(model), lengths, SamplingOptions(sampler="ddim", steps=4, seed=[5, 6], progress=False))
    z = start_noise((2, 10, 263), [5, 6], "cpu")
    graded = model.sample(_conditions(model), lengths, SamplingOptions(sampler="ddim", steps=4, noise=z, grad=True,
                                                                        progress=False))
    assert graded.requires_grad and torch.equal(graded.detach(), plain)


def _hand_penalty(z: np.ndarray, min_length: int) -> float:
    total, x = 0.0, z
    while True:
        T = x.shape[0]
        r = sum(float(np.sum(x[t] * x[t - 1])) for t in range(T)) / x.size  # t - 1 = -1: the last frame
        total += r * r
        if T <= min_length:
            return total
        n = T // 2 * 2
        x = np.stack([(x[2 * i] + x[2 * i + 1]) / 2 for i in range(n // 2)])


@pytest.mark.parametrize("T", [8, 7, 13])
def test_decorrelation_penalty_matches_a_hand_computation(T):
    z = torch.randn(3, T, 4, generator=torch.Generator().manual_seed(T), dtype=torch.float64)
    got = decorrelation_penalty(z, 2)
    want = [_hand_penalty(z[b].numpy(), 2) for b in range(3)]
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-12)


def test_decorrelation_penalty_sees_a_drift_along_time():
    z = torch.randn(1, 64, 8, generator=torch.Generator().manual_seed(0))
    drift = z + torch.linspace(-2, 2, 64)[None, :, None]
    assert float(decorrelation_penalty(drift)) > 10 * float(decorrelation_penalty(z))


def test_learning_rate_warms_up_then_decays():
    c = NoiseOptConfig(iterations=100, warm_up=10)
    assert c.lr_factor(0) == 0.0 and c.lr_factor(5) == pytest.approx(0.5 * (math.cos(math.pi * 0.05) + 1) / 2)
    assert c.lr_factor(50) == pytest.approx(0.5) and c.lr_factor(99) < 0.01
    assert NoiseOptConfig(iterations=100, warm_up=0, cosine_decay=False).lr_factor(99) == 1.0


def test_iteration_zero_is_the_plain_deterministic_sample_and_the_scene_loss_falls(model):
    sdf, lengths = _room(), torch.tensor([16, 12])
    starts = torch.tensor([[0.0, 0.0, 0.0], [0.3, -0.2, 1.0]])
    config = NoiseOptConfig(iterations=25, lr=0.1, warm_up=2, ddim_steps=4, margin=0.05)
    criterion = scene_criterion(model, [sdf, sdf], starts, lengths, config)
    run = SamplingOptions(w_t=2.5, seed=[3, 4], progress=False)
    result = optimise_stage_noise(model, _conditions(model), lengths, run, config, criterion, progress=False)
    plain = model.sample(_conditions(model), lengths, run.but(sampler="ddim", steps=4))
    assert torch.equal(result.x_start, plain)
    before, after = criterion(result.x_start)["scene"], criterion(result.x)["scene"]
    assert float(before.min()) > 0.1  # both start inside the block
    assert bool((after < 0.7 * before).all())
    assert [e["iteration"] for e in result.log] == [*range(25), "final"]
    assert result.log[0]["scene"] == pytest.approx(before.tolist(), rel=1e-5)
    assert result.log[-1]["scene"] == pytest.approx(after.tolist(), rel=1e-5)
    assert result.log[0]["lr"] == 0.0 and set(result.log[0]) >= {"loss", "scene", "decorrelation"}


def test_goal_term_pulls_the_final_root(model):
    lengths = torch.tensor([14])
    config = NoiseOptConfig(iterations=20, lr=0.1, warm_up=0, ddim_steps=3, decorrelation_weight=0.0, goal_weight=1.0)
    criterion = scene_criterion(model, [_room()], torch.tensor([[1.5, 1.5, 0.0]]), lengths, config,
                                goals=torch.tensor([[1.5, 0.5]]))
    result = optimise_stage_noise(model, _conditions(model, 1), lengths, SamplingOptions(seed=[0], progress=False),
                                  config, criterion, progress=False)
    assert result.log[-1]["goal"][0] < 0.8 * result.log[0]["goal"][0]


@pytest.mark.parametrize("changes, key", [({"iterations": 0}, "iterations"), ({"iterations": -3}, "iterations"),
                                          ({"lr": 0.0}, "lr"), ({"lr": -1e-2}, "lr"), ({"margin": -0.01}, "margin"),
                                          ({"ddim_steps": 0}, "ddim_steps"), ({"lr": float("nan")}, "lr")])
def test_config_refuses_bad_values_by_name(changes, key):
    with pytest.raises(ValueError, match=f"^{key} must be"):
        NoiseOptConfig(**changes)


def test_config_round_trips():
    c = NoiseOptConfig(iterations=30, margin=0.02)
    assert NoiseOptConfig.from_dict(c.to_dict()) == c
