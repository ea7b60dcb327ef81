"""DPM-Solver++(2M): on Gaussian data, where the exact x0 predictor and the exact
probability-flow ODE solution are known in closed form, it is closer to the ODE solution at 10 steps
than DDIM; its first step is DDIM's; the name dispatch. (Dual CFG, imputation and the oracle and
exact-Gaussian checks run for every loop in test_diffusion_samplers.py.)"""

from __future__ import annotations

import math

import pytest
import torch

from sceneadapt.diffusion import SAMPLERS, DiffusionSchedule, ddim_sample_loop, dpmpp_2m_sample_loop, sample_loop
from sceneadapt.errors import InputError

MU, S = 1.5, 0.4  # data x0 ~ N(MU, S²) per entry


def exact_x0(schedule: DiffusionSchedule):
    """E[x0 | x_t] for the Gaussian data: the Bayes-optimal x0 denoiser."""
    ab = schedule.alphas_cumprod

    def fn(x_t, t, cond):
        a = ab[t].double().reshape(-1, 1, 1)
        return (MU + a.sqrt() * S**2 / (a * S**2 + 1 - a) * (x_t.double() - a.sqrt() * MU)).float()

    return fn


def ode_solution(x_T: torch.Tensor, schedule: DiffusionSchedule) -> torch.Tensor:
    """The probability-flow ODE from x_T at the last trained step to t = 0: for Gaussian data the flow
    keeps the standardised coordinate, x_t = α_t MU + √(α_t² S² + σ_t²) z (the marginal's own form)."""
    ab = float(schedule.alphas_cumprod[-1])
    z = (x_T.double() - math.sqrt(ab) * MU) / math.sqrt(ab * S**2 + 1 - ab)
    return MU + S * z


def test_dpm_solver_beats_ddim_at_10_steps_on_the_exact_ode():
    sched = DiffusionSchedule(1000)
    x_T = torch.randn(256, 1, 8, generator=torch.Generator().manual_seed(0))
    target = ode_solution(x_T, sched)
    err = {}
    for name in ("ddim", "dpm++2m"):
        for steps in (10, 20, 50):
            out = sample_loop(name, exact_x0(sched), tuple(x_T.shape), sched, steps=steps, noise=x_T, progress=False)
            err[name, steps] = float((out.double() - target).abs().mean())
    # measured: DDIM 0.058 / 0.029 / 0.012, DPM++(2M) 0.030 / 0.0034 / 0.0008 at 10 / 20 / 50 steps
    assert err["dpm++2m", 10] < 0.75 * err["ddim", 10]
    assert err["dpm++2m", 20] < 0.5 * err["ddim", 50]  # 20 steps of DPM++ beat 50 of DDIM here
    assert err["dpm++2m", 50] < err["dpm++2m", 20] < err["dpm++2m", 10]  # and it converges


def test_first_step_is_ddims_first_order_update():
    sched = DiffusionSchedule(1000)
    x_T = torch.randn(4, 3, 5, generator=torch.Generator().manual_seed(1))
    seen: dict[str, list[torch.Tensor]] = {"ddim": [], "dpm": []}

    def recorder(key):
        inner = exact_x0(sched)
        return lambda x, t, c: seen[key].append(x.clone()) or inner(x, t, c)

    ddim_sample_loop(recorder("ddim"), tuple(x_T.shape), sched, steps=10, noise=x_T, progress=False)
    dpmpp_2m_sample_loop(recorder("dpm"), tuple(x_T.shape), sched, steps=10, noise=x_T, progress=False)
    assert len(seen["dpm"]) == len(seen["ddim"]) == 10  # one denoiser call per step, as DDIM
    torch.testing.assert_close(seen["dpm"][1], seen["ddim"][1], rtol=1e-5, atol=1e-5)  # after step one
    assert not torch.allclose(seen["dpm"][2], seen["ddim"][2], atol=1e-4)  # then the second-order term acts


@pytest.mark.parametrize("steps", [1, 2, 7])
def test_short_schedules_and_respacing_end_at_the_prediction(steps):
    target = torch.randn(2, 3, 4, generator=torch.Generator().manual_seed(2))
    out = dpmpp_2m_sample_loop(lambda x, t, c: target, (2, 3, 4), DiffusionSchedule(50), steps=steps, progress=False)
    torch.testing.assert_close(out, target, rtol=1e-5, atol=1e-5)


def test_bf16_autocast_and_names():
    lin = torch.nn.Linear(4, 4)
    out = sample_loop("dpm++2m", lambda x, t, c: lin(x), (1, 2, 4), DiffusionSchedule(50), steps=3,
                      autocast_dtype=torch.bfloat16, progress=False)
    assert out.dtype == torch.float32 and torch.isfinite(out).all()
    assert SAMPLERS == ("ddim", "ddpm", "dpm++2m")
    with pytest.raises(InputError, match=r"sampler: must be one of ddim \| ddpm \| dpm\+\+2m, got 'euler'"):
        sample_loop("euler", lambda x, t, c: x, (1, 2, 4), DiffusionSchedule(50))
