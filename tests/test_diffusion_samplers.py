"""sceneadapt.diffusion.samplers: DDPM / DDIM / DPM-Solver++(2M) loops, respacing, imputation, bf16, inference mode."""

from __future__ import annotations

import pytest
import torch

from sceneadapt.backbones import MDM
from sceneadapt.diffusion import (
    DiffusionSchedule,
    Guidance,
    GuidedDenoiser,
    Imputation,
    ddim_sample_loop,
    dpmpp_2m_sample_loop,
    p_sample_loop,
    stack_conditions,
)
from sceneadapt.errors import InputError


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny tensors over hundreds of steps: a second (shared, busy) core only adds sync waits."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def clean_sample(shape=(2, 7, 263)):
    return torch.randn(shape, generator=torch.Generator().manual_seed(5))


@pytest.mark.parametrize("loop, kw", [(ddim_sample_loop, {}), (ddim_sample_loop, {"eta": 1.0}), (p_sample_loop, {}),
                                      (dpmpp_2m_sample_loop, {})])
@pytest.mark.parametrize("T, steps", [(50, None), (1000, 20)])
def test_oracle_denoiser_returns_the_clean_sample(loop, kw, T, steps):
    x_clean = clean_sample()
    oracle = lambda x_t, t, cond: x_clean  # noqa: E731
    out = loop(oracle, tuple(x_clean.shape), DiffusionSchedule(T), steps=steps, progress=False,
               generator=torch.Generator().manual_seed(0), **kw)
    torch.testing.assert_close(out, x_clean, rtol=1e-5, atol=1e-5)


def gaussian_denoiser(schedule: DiffusionSchedule, mu: float, s: float):
    """The exact E[x0 | x_t] for data x0 ~ N(mu, s²) per entry."""
    ab = schedule.alphas_cumprod.float()

    def fn(x_t, t, cond):
        a = ab[t].reshape(-1, 1, 1)
        return mu + a.sqrt() * s**2 / (a * s**2 + 1 - a) * (x_t - a.sqrt() * mu)

    return fn


@pytest.mark.parametrize("loop, steps, rel", [(p_sample_loop, None, 0.02), (ddim_sample_loop, None, 0.02),
                                              (ddim_sample_loop, 50, 0.05), (dpmpp_2m_sample_loop, 20, 0.02)])
def test_exact_denoiser_samples_the_data_distribution(loop, steps, rel):
    """With the Bayes-optimal x0 denoiser of a Gaussian, samples have the data's mean and std
    (T = 1000: at 50 steps ancestral sampling with x̂0 = E[x0 | x_t] is ~8% under-dispersed)."""
    sched = DiffusionSchedule(1000)
    out = loop(gaussian_denoiser(sched, 1.5, 0.4), (4000, 1, 4), sched, steps=steps, progress=False,
               generator=torch.Generator().manual_seed(0))
    assert float(out.mean()) == pytest.approx(1.5, abs=0.02)
    assert float(out.std()) == pytest.approx(0.4, rel=rel)


def test_denoiser_sees_original_timesteps_of_a_respaced_schedule():
    seen = []
    fn = lambda x_t, t, cond: seen.append(t.tolist()) or torch.zeros_like(x_t)  # noqa: E731
    ddim_sample_loop(fn, (2, 3, 4), DiffusionSchedule(1000), steps=4, progress=False)
    assert seen == [[999, 999], [666, 666], [333, 333], [0, 0]]


def test_ddim_eta0_is_deterministic_given_noise():
    torch.manual_seed(0)
    m = MDM(text_dim=8, latent_dim=32, num_layers=1, num_heads=4, ff_size=64, dropout=0.0).eval()
    text = torch.randn(2, 8)
    fn = lambda x_t, t, cond: m(x_t, t, cond)  # noqa: E731
    noise = torch.randn(2, 5, 263)
    a = ddim_sample_loop(fn, (2, 5, 263), DiffusionSchedule(50), cond=text, steps=5, noise=noise, progress=False)
    b = ddim_sample_loop(fn, (2, 5, 263), DiffusionSchedule(50), cond=text, steps=5, noise=noise, progress=False)
    assert torch.equal(a, b) and a.is_inference() and a.dtype == torch.float32


@pytest.mark.parametrize("loop", [ddim_sample_loop, dpmpp_2m_sample_loop])
def test_dual_cfg_sampler_with_zero_scene_weight_equals_text_sampler(loop):
    torch.manual_seed(0)
    m = MDM(text_dim=8, latent_dim=32, num_layers=1, num_heads=4, ff_size=64, dropout=0.0).eval()
    B, text = 2, torch.randn(2, 8)
    scene_bias = torch.randn(B, 1, 263)

    def model_fn(x, t, c):  # the scene term shifts the prediction: D(∅,S) != D(∅,∅)
        return m(x, t, c["text_emb"], uncond=c["uncond"]) + c["has_scene"].float()[:, None, None] * scene_bias.repeat(3, 1, 1)[: x.shape[0]]

    def term(use_text, use_scene):
        return {"text_emb": text, "uncond": torch.full((B,), not use_text), "has_scene": torch.full((B,), use_scene)}

    noise, sched = torch.randn(B, 4, 263), DiffusionSchedule(50)
    run = lambda g, terms: loop(GuidedDenoiser(model_fn, g), (B, 4, 263), sched,  # noqa: E731
                                cond=stack_conditions(terms), steps=5, noise=noise, progress=False)
    dual = run(Guidance.dual(2.5, 0.0), [term(False, False), term(True, False), term(False, True)])
    text_only = run(Guidance.text(2.5), [term(False, False), term(True, False)])
    torch.testing.assert_close(dual, text_only, rtol=1e-5, atol=1e-5)
    with_scene = run(Guidance.dual(2.5, 1.0), [term(False, False), term(True, False), term(False, True)])
    assert not torch.allclose(with_scene, text_only, atol=1e-3)


@pytest.mark.parametrize("loop", [ddim_sample_loop, p_sample_loop, dpmpp_2m_sample_loop])
def test_imputation_per_frame_key_mask(loop):
    gt = clean_sample((2, 10, 263))
    key = torch.zeros(2, 10, dtype=torch.bool)
    key[:, [0, 4, 9]] = True
    key[1, 6] = True
    seen = []

    def fn(x_t, t, cond):
        seen.append(x_t)
        return torch.randn(x_t.shape, generator=torch.Generator().manual_seed(int(t[0])))

    out = loop(fn, (2, 10, 263), DiffusionSchedule(50), steps=10, impute=Imputation(gt, key), progress=False)
    torch.testing.assert_close(out[key], gt[key], rtol=1e-5, atol=1e-5)
    assert not torch.allclose(out[~key], gt[~key], atol=0.1)


def test_imputation_per_feature_mask():
    gt = clean_sample((1, 6, 263))
    mask = torch.zeros(1, 6, 263, dtype=torch.bool)
    mask[..., :4] = True  # the root only, every frame
    out = ddim_sample_loop(lambda x, t, c: torch.zeros_like(x), (1, 6, 263), DiffusionSchedule(50), steps=5,
                           impute=Imputation(gt, mask), progress=False)
    torch.testing.assert_close(out[..., :4], gt[..., :4], rtol=1e-5, atol=1e-5)
    assert float(out[..., 4:].abs().max()) < 1e-5


def test_bf16_autocast_runs_the_denoiser_in_bf16_and_casts_weights_once():
    from torch.profiler import ProfilerActivity, profile

    dtypes = []
    lin = torch.nn.Linear(263, 263)

    def fn(x_t, t, cond):
        y = lin(x_t)
        dtypes.append(y.dtype)
        return y

    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        out = ddim_sample_loop(fn, (2, 3, 263), DiffusionSchedule(50), steps=3, autocast_dtype=torch.bfloat16,
                               progress=False)
    assert dtypes == [torch.bfloat16] * 3 and out.dtype == torch.float32 and torch.isfinite(out).all()
    assert not out.requires_grad
    weight_casts = sum(e.count for e in prof.key_averages(group_by_input_shape=True)
                       if e.key == "aten::_to_copy" and e.input_shapes and e.input_shapes[0] == [263, 263])
    assert weight_casts == 1  # one autocast region for the whole loop: cached bf16 weights


def test_fp32_loop_runs_in_inference_mode():
    lin = torch.nn.Linear(263, 263)
    out = p_sample_loop(lambda x, t, c: lin(x), (1, 2, 263), DiffusionSchedule(50), steps=2, progress=False)
    assert out.is_inference() and not out.requires_grad


def test_progress_bar(capsys):
    ddim_sample_loop(lambda x, t, c: x, (1, 2, 3), DiffusionSchedule(50), steps=3, progress=True)
    assert "DDIM" in capsys.readouterr().err


def test_bad_input():
    sched, shape = DiffusionSchedule(50), (2, 4, 263)
    fn = lambda x, t, c: x  # noqa: E731
    gt = torch.zeros(shape)
    with pytest.raises(InputError, match=r"imputation: key mask must be bool \(2, 4\) or \(2, 4, 263\)"):
        ddim_sample_loop(fn, shape, sched, impute=Imputation(gt, torch.zeros(2, 5, dtype=torch.bool)), progress=False)
    with pytest.raises(InputError, match="key mask must be bool"):
        ddim_sample_loop(fn, shape, sched, impute=Imputation(gt, torch.zeros(2, 4)), progress=False)
    bad = gt.clone()
    bad[0, 1, 7] = float("nan")
    key = torch.zeros(2, 4, dtype=torch.bool)
    key[0, 1] = True
    with pytest.raises(InputError, match="keyframe values contain NaN"):
        p_sample_loop(fn, shape, sched, impute=Imputation(bad, key), progress=False)
    key[0, 1] = False  # NaN outside the keyframes is never read
    ddim_sample_loop(fn, shape, sched, steps=2, impute=Imputation(bad, key), progress=False)
    with pytest.raises(InputError, match=r"keyframe values must be \(2, 4, 263\)"):
        ddim_sample_loop(fn, shape, sched, impute=Imputation(gt[:, :3], key[:, :3]), progress=False)
    with pytest.raises(InputError, match="eta must be >= 0"):
        ddim_sample_loop(fn, shape, sched, eta=-0.1, progress=False)
    with pytest.raises(InputError, match=r"noise must be \(2, 4, 263\)"):
        ddim_sample_loop(fn, shape, sched, noise=torch.zeros(2, 4, 262), progress=False)
