"""Timestep spacings of a respaced run: every spacing gives distinct timesteps that start at
T−1 and end at 0, each is what its name says, the option reaches the loops, and on Gaussian data
(exact x0 predictor, exact ODE solution, as in test_dpm_solver.py) every spacing converges."""

from __future__ import annotations

import pytest
import torch
from test_dpm_solver import exact_x0, ode_solution

from sceneadapt.diffusion import SPACINGS, DiffusionSchedule, SamplingConfig, check_spacing, sample_loop, space_timesteps
from sceneadapt.errors import InputError


@pytest.mark.parametrize("spacing", SPACINGS)
@pytest.mark.parametrize("T,n", [(50, 2), (50, 10), (50, 20), (50, 49), (50, 50), (1000, 10), (1000, 50), (3, 3)])
def test_steps_are_distinct_and_span_the_schedule(spacing, T, n):
    kept = space_timesteps(T, n, spacing, DiffusionSchedule(T).alphas_cumprod)
    assert len(kept) == n
    assert all(b > a for a, b in zip(kept, kept[1:]))  # strictly increasing: sampling order strictly decreasing
    assert kept[0] == 0 and kept[-1] == T - 1


def test_uniform_is_mdms_and_the_default():
    ab = DiffusionSchedule(50).alphas_cumprod
    assert space_timesteps(50, 10) == space_timesteps(50, 10, "uniform", ab) == [0, 5, 11, 16, 22, 27, 33, 38, 44, 49]
    assert DiffusionSchedule(50).respace(10).timestep_map.tolist() == [0, 5, 11, 16, 22, 27, 33, 38, 44, 49]
    assert SamplingConfig().spacing == "uniform"


def test_quadratic_is_ddims_quad_spacing():
    # DDIM's "quad": t_i = (T−1)(i/(n−1))², rounded
    assert space_timesteps(1000, 10, "quadratic") == [0, 12, 49, 111, 197, 308, 444, 604, 789, 999]


@pytest.mark.parametrize("spacing,curve", [
    ("logsnr", lambda ab: 0.5 * torch.log(ab / (1 - ab))),
    ("karras", lambda ab: ((1 - ab) / ab).sqrt() ** (1 / 7)),
])
def test_logsnr_and_karras_are_even_in_their_coordinate(spacing, curve):
    """λ (logsnr) or σ^{1/ρ} (karras) steps are even over the low and middle noise levels, to the
    rounding of t (near T−1 the cosine schedule's λ moves by ~0.1 per t, and snapping to distinct
    integer timesteps shifts the noisiest few)."""
    ab = DiffusionSchedule(1000).alphas_cumprod.double()
    kept = space_timesteps(1000, 12, spacing, ab)
    c = curve(ab)[kept[:7]]
    gaps = (c[1:] - c[:-1]).abs()
    assert float(gaps.max() - gaps.min()) < 0.1 * float(gaps.mean())


def test_the_option_reaches_the_loop_and_bad_names_are_refused():
    seen = []
    sample_loop("dpm++2m", lambda x, t, c: seen.append(int(t[0])) or torch.zeros_like(x), (1, 2, 3), DiffusionSchedule(50),
                steps=10, spacing="quadratic", progress=False)
    assert seen == [49, 39, 30, 22, 15, 10, 5, 2, 1, 0]
    with pytest.raises(InputError, match="uniform"):
        check_spacing("cosine")
    with pytest.raises(InputError):
        DiffusionSchedule(50).respace(10, "trailing")
    with pytest.raises(ValueError, match="spacing"):
        SamplingConfig(spacing="trailing")


@pytest.mark.parametrize("spacing", SPACINGS)
def test_every_spacing_converges_on_the_exact_ode(spacing):
    sched = DiffusionSchedule(1000)
    x_T = torch.randn(128, 1, 8, generator=torch.Generator().manual_seed(0))
    target = ode_solution(x_T, sched)
    err = [float((sample_loop("dpm++2m", exact_x0(sched), tuple(x_T.shape), sched, steps=n, spacing=spacing,
                              noise=x_T, progress=False).double() - target).abs().mean()) for n in (10, 25, 100)]
    # measured (10 / 25 / 100 steps): uniform 0.031 / 0.0009 / 0.0003, quadratic 0.010 / 0.0015 / 0.00004,
    # logsnr 0.0030 / 0.0031 / 0.0001, karras 0.0089 / 0.0094 / 0.0004
    assert err[0] < 0.05 and err[2] < min(err[:2]) and err[2] < 1e-3
