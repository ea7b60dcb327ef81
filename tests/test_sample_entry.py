"""The one sampling entry, ``stage.sample(conditions, lengths, sampling)``, pinned to the solver loop itself:
for every stage, the samples equal (``torch.equal``) what ``diffusion.sample_loop`` gives when it is handed
the stage's denoiser, stacked conditions, constraints and noise spelled out here from the paper's sampling
(text CFG, Stage 1's conditional keyframe denoiser, dual CFG), so a change of numbers in the entry or in a
stage's ``denoiser`` fails here, whatever else moves with it."""

from __future__ import annotations

import contextlib

import pytest
import torch
from tiny_stage_files import tiny_stages

from sceneadapt.datamodules.batch import lengths_to_pad_mask, sampling_pad_mask
from sceneadapt.diffusion import Guidance, GuidedDenoiser, Imputation, KeyframeWarp, SampleNoise, StartAnchor, sample_loop
from sceneadapt.diffusion.guidance import interval_timesteps, stack_conditions
from sceneadapt.diffusion.samplers import SamplingOptions
from sceneadapt.errors import InputError
from sceneadapt.stages.common import Conditions

LENGTHS = [16, 12]


@pytest.fixture(scope="module")
def stages(tmp_path_factory):
    return tiny_stages(tmp_path_factory.mktemp("entry"))


@pytest.fixture(scope="module")
def inputs():
    g = torch.Generator().manual_seed(0)
    emb = torch.randn(2, 16, generator=g)
    kf = torch.randn(2, 16, 263, generator=g)
    key = torch.zeros(2, 16, dtype=torch.bool)
    key[0, [0, 8, 15]] = True
    key[1, [3, 11]] = True  # sample 1 has no keyframe at frame 0: the start anchor moves it
    grid = (torch.rand(2, 1, 24, 24, 24, generator=g) > 0.9).float()
    return emb, kf.masked_fill(~key[..., None], 0.0), key, grid


def _pad():
    return lengths_to_pad_mask(torch.tensor(LENGTHS), max(LENGTHS))


def _loop(model, sampler, fn, cond, steps, noise, warp=None, impute=None, cache=False):
    run_t = model.schedule.respace(steps, "uniform").timestep_map
    scope = model.handle.static_cache(timesteps=run_t) if cache else contextlib.nullcontext()
    with scope:
        x = sample_loop(sampler, fn, (2, 16, 263), model.schedule, cond=cond, steps=steps, warp=warp, impute=impute,
                        generator=noise, progress=False)
    return x.clone().masked_fill(_pad()[..., None], 0.0)


def test_stage0_text_guidance_is_the_loop_with_two_stacked_terms(stages, inputs):
    m, (emb, kf, key, _) = stages["stage0"], inputs
    pad = sampling_pad_mask(_pad())
    ones, null = torch.ones(2, dtype=torch.bool), torch.zeros(2, dtype=torch.bool)
    cond = stack_conditions([{"text_emb": emb, "pad_mask": pad, "uncond": ones},
                             {"text_emb": emb, "pad_mask": pad, "uncond": null}])
    fn = GuidedDenoiser(lambda x, t, c: m.predict_x0(x, t, c["text_emb"], pad_mask=c["pad_mask"], uncond=c["uncond"]),
                        Guidance.text(3.0))
    fn.guided_timesteps = frozenset(interval_timesteps(m.schedule.alphas_cumprod,
                                                       m.schedule.respace(4, "uniform").timestep_map.tolist(), (0.5, 5.0)))
    want = _loop(m, "ddpm", fn, cond, 4, SampleNoise([3, 4]), warp=StartAnchor(m.mean, m.std))
    got = m.sample(Conditions(text_emb=emb), LENGTHS,
                   SamplingOptions(steps=4, sampler="ddpm", spacing="uniform", w_t=3.0, guidance_interval=(0.5, 5.0), seed=[3, 4], progress=False))
    assert torch.equal(got, want)
    # imputation (MDM's inbetweening baseline): keyframes pasted into every x̂0, warped through first
    solo = GuidedDenoiser(lambda x, t, c: m.predict_x0(x, t, c["text_emb"], pad_mask=c["pad_mask"], uncond=c["uncond"]),
                          Guidance.conditional())
    warp = KeyframeWarp(kf, key, "root")
    want = _loop(m, "ddim", solo, {"text_emb": emb, "pad_mask": pad, "uncond": null}, 3, torch.Generator().manual_seed(5),
                 warp=warp, impute=Imputation(kf, key))
    got = m.sample(Conditions(text_emb=emb, keyframes=kf, key_mask=key), LENGTHS,
                   SamplingOptions(steps=3, sampler="ddim", spacing="uniform", w_t=1.0, keyframe_warp="root", anchor_start=False, seed=5, progress=False))
    assert torch.equal(got, want)


@pytest.mark.parametrize("row", ["cakey", "lora"])
def test_stage1_is_the_loop_over_its_keyframe_denoiser(stages, inputs, row):
    m, (_, kf, key, _) = stages[row], inputs
    cond = {"keyframes": kf, "key_mask": key, "pad_mask": sampling_pad_mask(_pad())}
    fn = GuidedDenoiser(lambda x, t, c: m.denoise(x, t, c["keyframes"], c["key_mask"], c["pad_mask"]), Guidance.conditional())
    anchor = StartAnchor(m.mean, m.std, ~key[:, 0], KeyframeWarp(kf, key, "all"))
    impute = Imputation(kf, key) if row == "lora" else None  # LoRA's keyframes enter as CondMDI's
    want = _loop(m, "dpm++2m", fn, cond, 3, torch.Generator().manual_seed(2), warp=anchor, impute=impute, cache=True)
    got = m.sample(Conditions(keyframes=kf, key_mask=key), LENGTHS,
                   SamplingOptions(steps=3, sampler="dpm++2m", spacing="uniform", keyframe_warp="all", anchor_start=True, seed=2, progress=False))
    assert torch.equal(got, want)


def test_stage2_dual_guidance_is_the_loop_with_three_stacked_terms(stages, inputs):
    m, (emb, kf, key, grid) = stages["stage2"], inputs
    with torch.no_grad():
        patch, cls = m.encode_scene(grid)
    yes, no = torch.ones(2, dtype=torch.bool), torch.zeros(2, dtype=torch.bool)
    pad = sampling_pad_mask(_pad())
    terms = [(yes, no), (no, no), (yes, yes)]  # (∅,∅) (T,∅) (∅,S)
    cond = stack_conditions([{"text_emb": emb, "uncond": u, "pad_mask": pad, "patch": patch, "cls": cls, "has_scene": s,
                              "keyframes": kf, "key_mask": key} for u, s in terms])

    def model_fn(x, t, c):
        return m.adapted_call(x, t, c["text_emb"], c["uncond"], c["pad_mask"], scene=(c["patch"], c["cls"]),
                              has_scene=c["has_scene"], keyframes=c["keyframes"], key_mask=c["key_mask"])

    anchor = StartAnchor(m.mean, m.std, ~key[:, 0])
    want = _loop(m, "ddim", GuidedDenoiser(model_fn, Guidance.dual(2.5, 0.5)), cond, 3, SampleNoise([7, 8]), warp=anchor,
                 cache=True)
    got = m.sample(Conditions(text_emb=emb, keyframes=kf, key_mask=key, scene=grid), LENGTHS,
                   SamplingOptions(steps=3, sampler="ddim", spacing="uniform", w_t=2.5, w_s=0.5, seed=[7, 8],
                                   progress=False))
    assert torch.equal(got, want)


def test_given_noise_is_the_start_and_predict_step_samples_with_the_recipe(stages, inputs):
    m, (emb, *_) = stages["stage0"], inputs
    run = SamplingOptions(steps=3, sampler="ddim", progress=False)  # DDIM, η = 0: x_T is the run's only draw
    noise = torch.randn(2, 16, 263, generator=torch.Generator().manual_seed(9))
    given = m.sample(Conditions(text_emb=emb), LENGTHS, run.but(noise=noise))
    assert torch.equal(given, m.sample(Conditions(text_emb=emb), LENGTHS, run.but(seed=9)))
    assert not torch.equal(given, m.sample(Conditions(text_emb=emb), LENGTHS, run.but(seed=10)))
    m.sample_steps = 3
    torch.manual_seed(0)
    out = m.predict_step({"text_emb": emb, "lengths": torch.tensor(LENGTHS)}, 0)["motion"]
    torch.manual_seed(0)
    assert torch.equal(out, m.sample(Conditions(text_emb=emb), LENGTHS, m.default_sampling(progress=False)))


def test_conditions_a_stage_was_not_trained_on_are_one_clear_error(stages, inputs):
    emb, kf, key, grid = inputs
    with pytest.raises(InputError, match="scene needs a Stage 2"):
        stages["stage0"].sample(Conditions(text_emb=emb, scene=grid), LENGTHS, SamplingOptions(steps=2, progress=False))
    with pytest.raises(InputError, match="scene needs a Stage 2"):
        stages["cakey"].sample(Conditions(keyframes=kf, key_mask=key, scene=grid), LENGTHS)
    with pytest.raises(InputError, match="^keyframes: a Stage 1"):
        stages["cakey"].sample(Conditions(text_emb=emb), LENGTHS)
    with pytest.raises(InputError, match="2 lengths for a batch of 1"):
        stages["stage2"].sample(Conditions(text_emb=emb[:1]), LENGTHS)
