"""sceneadapt.diffusion.schedule: cosine values, respacing, q_sample and the posterior."""

from __future__ import annotations

import math

import pytest
import torch

from sceneadapt.diffusion import DiffusionSchedule, cosine_alpha_bar, space_timesteps
from sceneadapt.errors import InputError


@pytest.mark.parametrize("T", [1000, 50])
def test_cosine_alpha_bar_values(T):
    s = DiffusionSchedule(T)
    ab = s.alphas_cumprod
    assert ab.shape == (T,) and ab.dtype == torch.float64
    assert bool((ab[1:] < ab[:-1]).all())  # strictly decreasing
    assert 1 - ab[0] < 2.0 / T  # ≈ 1 at the first step (1 - 4e-5 at T=1000, 1 - 1.7e-3 at T=50)
    assert ab[-1] < 1e-6  # ≈ 0 at the last
    assert float(s.betas.max()) <= 0.999
    # closed form: ᾱ_t = ᾱ((t+1)/T) / ᾱ(0) wherever the 0.999 clip did not bite
    f = cosine_alpha_bar(torch.arange(1, T + 1, dtype=torch.float64) / T) / cosine_alpha_bar(torch.zeros((), dtype=torch.float64))
    torch.testing.assert_close(ab[: T - 2], f[: T - 2], rtol=1e-9, atol=1e-12)


def test_t1000_first_beta_matches_formula():
    s = DiffusionSchedule(1000)
    g = lambda x: math.cos((x + 0.008) / 1.008 * math.pi / 2) ** 2  # noqa: E731
    assert float(s.betas[0]) == pytest.approx(1 - g(0.001) / g(0.0), rel=1e-10)
    assert float(s.betas[-1]) == pytest.approx(0.999)


def test_respacing_keeps_alpha_bar_and_maps_timesteps():
    s = DiffusionSchedule(1000)
    r = s.respace(50)
    kept = space_timesteps(1000, 50)
    assert len(kept) == 50 and kept[0] == 0 and kept[-1] == 999
    assert r.num_timesteps == 50 and r.timestep_map.tolist() == kept
    torch.testing.assert_close(r.alphas_cumprod, s.alphas_cumprod[kept], rtol=1e-10, atol=1e-15)
    assert s.respace(None) is s and s.respace(1000) is s
    assert s.respace([0, 10, 999]).timestep_map.tolist() == [0, 10, 999]
    # respacing a respaced schedule maps back to the original timesteps
    assert r.respace([0, 49]).timestep_map.tolist() == [0, 999]


def test_q_sample_moments():
    s = DiffusionSchedule(50)
    t = torch.full((20000,), 25, dtype=torch.long)
    x0 = torch.full((20000, 1, 1), 2.0)
    torch.manual_seed(0)
    xt = s.q_sample(x0, t).flatten()
    ab = float(s.alphas_cumprod[25])
    assert float(xt.mean()) == pytest.approx(2.0 * math.sqrt(ab), abs=0.03)
    assert float(xt.var()) == pytest.approx(1 - ab, rel=0.05)


@pytest.mark.parametrize("t", [1, 17, 49])
def test_posterior_matches_gaussian_conditioning(t):
    """q(x_{t-1} | x_t, x_0) by conditioning the joint Gaussian of (x_{t-1}, x_t) given x_0."""
    s = DiffusionSchedule(50)
    ab, ab_prev, alpha = s.alphas_cumprod[t], s.alphas_cumprod[t - 1], 1 - s.betas[t]
    cov, var_t = alpha.sqrt() * (1 - ab_prev), 1 - ab
    x0, xt = torch.tensor([[[0.7]]]), torch.tensor([[[-0.3]]])
    want_mean = ab_prev.sqrt() * 0.7 + cov / var_t * (-0.3 - ab.sqrt() * 0.7)
    want_var = (1 - ab_prev) - cov**2 / var_t
    mean, var, log_var = s.q_posterior_mean_variance(x0, xt, torch.tensor([t]))
    assert float(mean) == pytest.approx(float(want_mean), rel=1e-5)
    assert float(var) == pytest.approx(float(want_var), rel=1e-5)
    assert float(log_var) == pytest.approx(math.log(float(want_var)), rel=1e-5)


def test_eps_from_x0_inverts_q_sample():
    s = DiffusionSchedule(1000)
    x0, eps = torch.randn(4, 6, 263), torch.randn(4, 6, 263)
    t = torch.tensor([0, 10, 500, 998])
    torch.testing.assert_close(s.eps_from_x0(s.q_sample(x0, t, eps), t, x0), eps, rtol=1e-3, atol=1e-3)


def test_sample_timesteps_range():
    t = DiffusionSchedule(50).sample_timesteps(5000, generator=torch.Generator().manual_seed(0))
    assert t.dtype == torch.long and int(t.min()) == 0 and int(t.max()) == 49


def test_bad_input():
    with pytest.raises(InputError, match=r"steps must be in \[1, 1000\], got 0"):
        DiffusionSchedule(1000).respace(0)
    with pytest.raises(InputError, match="subset of"):
        DiffusionSchedule(50).respace([3, 50])
    with pytest.raises(InputError, match="unknown schedule 'sqrt'"):
        DiffusionSchedule(10, schedule="sqrt")
    with pytest.raises(InputError, match="num_timesteps must be >= 1"):
        DiffusionSchedule(0)
