"""Guidance on an interval of noise levels (Kynkäänniemi et al. 2024): inside the interval
every term runs and is combined; outside only the conditional (text) term runs and is returned as
is; the term evaluations are counted; chunked and one-call evaluation agree."""

from __future__ import annotations

import pytest
import torch

from sceneadapt.diffusion import DiffusionSchedule, Guidance, GuidedDenoiser, sample_loop, stack_conditions
from sceneadapt.errors import InputError
from sceneadapt.stages.common import Conditions
from sceneadapt.diffusion.samplers import SamplingOptions

B, T, F = 4, 6, 3


def _dual_cond():
    yes = torch.ones(B, dtype=torch.bool)
    text = torch.randn(B, 5, generator=torch.Generator().manual_seed(0))
    # term-major (∅,∅), (T,∅), (∅,S): a row's term is recoverable from its flags
    return stack_conditions([{"text": text, "uncond": u, "has_scene": s, "pad_mask": None}
                             for u, s in ((yes, ~yes), (~yes, ~yes), (yes, yes))])


def _recording_fn(log: list):
    def fn(x, t, c):
        terms = [("null", "text", "scene")[int(s) * 2 + int(not u)] for u, s in zip(c["uncond"], c["has_scene"])]
        log.append((int(t[0]), terms))
        code = (~c["uncond"]).float() * 1.0 + c["has_scene"].float() * 10.0  # (T,∅) -> 1, (∅,S) -> 10, (∅,∅) -> 0
        return x * 0.5 + code[:, None, None]
    return fn


@pytest.mark.parametrize("tokens", [10**6, 2 * T])
def test_the_right_terms_run_inside_and_outside(tokens):
    log: list = []
    g = Guidance.dual(2.0, 1.5)
    den = GuidedDenoiser(_recording_fn(log), g, tokens_per_call=tokens, guided_timesteps={20, 30})
    cond, x = _dual_cond(), torch.randn(B, T, F)
    inside = den(x, torch.full((B,), 30), cond)
    ran_inside = [term for _, terms in log for term in terms]
    assert sorted(set(ran_inside)) == ["null", "scene", "text"] and len(ran_inside) == 3 * B
    # dual CFG of the codes: 0 + 2.0 (1 − 0) + 1.5 (10 − 0) on top of x/2
    torch.testing.assert_close(inside, x * 0.5 + 2.0 + 15.0)
    log.clear()
    outside = den(x, torch.full((B,), 5), cond)
    assert [term for _, terms in log for term in terms] == ["text"] * B  # the conditional term alone
    torch.testing.assert_close(outside, x * 0.5 + 1.0)  # D(T,∅) unguided
    assert den.term_evals == 3 + 1


def test_no_interval_is_guidance_everywhere_and_the_solo_term():
    assert Guidance.dual(2.5, 0.5).solo_term == 1 and Guidance.text(2.5).solo_term == 1
    assert Guidance(("null", "scene"), (1.0,)).solo_term == 1
    log: list = []
    den = GuidedDenoiser(_recording_fn(log), Guidance.dual(2.0, 1.5))
    den(torch.randn(B, T, F), torch.full((B,), 5), _dual_cond())
    assert len(log[0][1]) == 3 * B and den.term_evals == 3


def test_a_sampling_run_counts_its_calls():
    log: list = []
    sched = DiffusionSchedule(50)
    run_t = sched.respace(10).timestep_map.tolist()  # [0, 5, 11, ..., 49]
    den = GuidedDenoiser(_recording_fn(log), Guidance.dual(2.0, 1.5), guided_timesteps=run_t[3:8])
    sample_loop("dpm++2m", den, (B, T, F), sched, steps=10, cond=_dual_cond(), progress=False)
    assert den.term_evals == 5 * 3 + 5 * 1  # 5 guided steps of 3 terms, 5 solo steps
    assert sorted(t for t, terms in log if len(terms) == B) == sorted(run_t[:3] + run_t[8:])  # the solo steps


def test_an_opaque_cond_cannot_be_sliced():
    den = GuidedDenoiser(lambda x, t, c: x, Guidance.dual(2.0, 1.5), guided_timesteps=[1])
    with pytest.raises(InputError, match="mapping"):
        den(torch.randn(B, T, F), torch.full((B,), 5), [1, 2, 3])


def test_interval_in_sigma_and_its_config():
    from sceneadapt.diffusion import SamplingConfig, interval_timesteps
    from sceneadapt.eval.recipe import SamplingSpec

    sched = DiffusionSchedule(50)
    run_t = sched.respace(10).timestep_map.tolist()  # σ: 0.04 0.20 0.41 0.60 0.89 1.08 1.84 2.80 6.36 1015
    assert interval_timesteps(sched.alphas_cumprod, run_t, (0.5, 3.0)) == [16, 22, 27, 33, 38]
    assert interval_timesteps(sched.alphas_cumprod, run_t, (0.0, float("inf"))) == run_t
    assert SamplingConfig(guidance_interval=[0.5, 3]).guidance_interval == (0.5, 3.0)
    assert SamplingConfig().guidance_interval is None and SamplingSpec().guidance_interval is None
    for bad in ([3.0, 0.5], [-1.0, 2.0], [1.0]):
        with pytest.raises(ValueError, match="guidance_interval"):
            SamplingConfig(guidance_interval=bad)


def test_a_stage_run_guides_only_inside_the_interval(monkeypatch):
    """Through a stage's sampler: the interval in σ picks the guided steps of the run, the others run
    the text term alone (B rows instead of 2B), and no interval is guidance at every step."""
    from tiny_stage_files import TINY

    from sceneadapt.diffusion import interval_timesteps
    from sceneadapt.stages import TextToMotion

    model = TextToMotion(**TINY).eval()
    seen: list[tuple[int, int]] = []
    real = model.backbone.forward
    monkeypatch.setattr(model.backbone, "forward", lambda x, t, *a, **k: seen.append((int(t[0]), x.shape[0])) or real(x, t, *a, **k))
    emb = torch.randn(2, 16)
    run_t = model.schedule.respace(6).timestep_map.tolist()
    guided = interval_timesteps(model.schedule.alphas_cumprod, run_t, (0.5, 5.0))
    assert 0 < len(guided) < len(run_t)
    model.sample(Conditions(text_emb=emb), [8, 8], SamplingOptions(w_t=2.5, steps=6, spacing="uniform", guidance_interval=(0.5, 5.0),
                                                  progress=False, seed=0))
    assert sorted(t for t, rows in seen if rows == 4) == sorted(guided)
    assert sorted(t for t, rows in seen if rows == 2) == sorted(set(run_t) - set(guided))
    seen.clear()
    model.sample(Conditions(text_emb=emb), [8, 8], SamplingOptions(w_t=2.5, steps=6, progress=False, seed=0))
    assert all(rows == 4 for _, rows in seen) and len(seen) == 6
