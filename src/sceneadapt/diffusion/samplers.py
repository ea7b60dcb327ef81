"""Ancestral DDPM, DDIM and DPM-Solver++(2M) sampling loops over an x0-predicting denoiser, with
keyframe imputation.

Every loop calls a generic ``denoise_fn(x_t (B, T, F), t (B,), cond) -> x̂0 (B, T, F)`` once per step
(a bare backbone wrapper, or a :class:`~sceneadapt.diffusion.guidance.GuidedDenoiser` that evaluates
all guidance terms in one batched call); ``t`` is the *original* timestep of a respaced schedule.

Per step, from ``x_t`` at respaced index i (docs/facts.md §2.1, §2.3):

1. ``x̂0 = denoise_fn(x_t, timestep_map[i], cond)`` (MDM samples with ``clip_denoised=False``: no clamp);
2. start anchor and keyframe warp (optional, docs/sampling.md "Start-pose anchoring", "Keyframe motion
   warping"): x̂0 turned and shifted so that its first frame is at the canonical start pose
   (:class:`StartAnchor`), and/or displaced through the keyframes on some channels, the keyframe offset
   interpolated linearly in time between them (:func:`~sceneadapt.motion.warp.warp_to_keyframes`;
   Witkin & Popović 1995);
3. imputation (MDM's inbetweening baseline, optional): ``x̂0 = where(mask, keyframes, x̂0)``;
4. DDPM: ``x_{i-1} = μ̃(x̂0, x_t) + σ̃ z`` (posterior mean, FIXED_SMALL variance);
   DDIM (Song et al. 2021): ``ε = (x_t/√ᾱ_i − x̂0)/√(1/ᾱ_i − 1)``,
   ``σ = η √((1−ᾱ_{i-1})/(1−ᾱ_i)) √(1 − ᾱ_i/ᾱ_{i-1})``,
   ``x_{i-1} = √ᾱ_{i-1} x̂0 + √(1−ᾱ_{i-1}−σ²) ε + σ z``; no noise at the last step.
   DPM-Solver++(2M) (Lu et al. 2022, Algorithm 2; docs/sampling.md): with ``α_i = √ᾱ_i``,
   ``σ_i = √(1−ᾱ_i)``, ``λ_i = log(α_i/σ_i)`` and ``h = λ_{i-1} − λ_i``,
   ``x_{i-1} = (σ_{i-1}/σ_i) x_i − α_{i-1} (e^{−h} − 1) D``, with ``D = x̂0`` at the first and the
   final update (there it is exactly DDIM's deterministic update) and otherwise the multistep
   estimate ``D = (1 + 1/(2r)) x̂0_i − 1/(2r) x̂0_{i+1}``, ``r = h_prev / h``: one denoiser call per
   step as DDIM, but second order in the step size along the probability-flow ODE. The final update
   (into the schedule's t = 0) is first order, as the solver authors' "lower order final": on the
   cosine schedule its λ-step is several times the previous one (λ 1.7 -> 5.0 at 10 evenly spaced
   steps of 1000), and extrapolating x̂0 over that (r ≈ 0.2) triples the 10-step error on Gaussian
   data (tests/test_dpm_solver.py) instead of reducing it.

The loops only ever ask the denoiser for x̂0, so any parameterisation converted to x0 before
guidance works with all of them. Which steps they visit is the schedule's respacing
(:func:`~sceneadapt.diffusion.schedule.space_timesteps`, ``spacing=``; docs/sampling.md).

The loops run without autograd unless asked (``grad=True``, for noise optimisation): under ``torch.inference_mode``
(results are inference tensors: ``.clone()`` them before using them in autograd), or, with ``autocast_dtype`` (e.g. bf16 on CPU or
GPU), under ``torch.no_grad`` inside ONE autocast region for the whole loop, because autocast's cache
of bf16 weight copies is inactive under inference mode and is cleared when a region exits: this way
the weights are cast once per sampling run instead of once per step. The update arithmetic stays in
float32 either way.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor
from tqdm.auto import tqdm

from sceneadapt.diffusion.constraints import Imputation, KeyframeWarp, StartAnchor
from sceneadapt.diffusion.sampler_names import SAMPLERS, check_sampler, check_steps
from sceneadapt.diffusion.sampler_quality import default_sampling
from sceneadapt.diffusion.schedule import DiffusionSchedule
from sceneadapt.errors import InputError

__all__ = ["SAMPLERS", "Imputation", "KeyframeWarp", "SampleNoise", "SamplingOptions", "StartAnchor",
           "check_sampler", "check_steps", "ddim_sample_loop", "dpmpp_2m_sample_loop", "noise_source", "p_sample_loop",
           "sample_loop", "sampling_region"]

DenoiseFn = Callable[[Tensor, Tensor, Any], Tensor]


class SampleNoise:
    """One CPU generator per sample: sample ``i``'s draws (``x_T`` and DDPM / DDIM-η noise) come from its own
    stream seeded with ``seeds[i]``, so its noise does not depend on which samples share its batch, on the
    batch's order, or on the device (drawn on the CPU, then moved). A sharded evaluation relies on this: an
    entry's sample is the same whichever process draws it (:mod:`sceneadapt.eval.shard`).

    >>> a = SampleNoise([3, 4]).randn((2, 5, 2), "cpu")
    >>> b = SampleNoise([4]).randn((1, 5, 2), "cpu")
    >>> bool(torch.equal(a[1], b[0]))
    True
    """

    def __init__(self, seeds: Sequence[int]):
        self.generators = [torch.Generator().manual_seed(int(s)) for s in seeds]

    def randn(self, shape: Sequence[int], device: torch.device | str | None) -> Tensor:
        """``(B, ...)`` standard normal noise, row ``i`` from generator ``i``, on ``device``."""
        if shape[0] != len(self.generators):
            raise InputError("seed", f"{len(self.generators)} per-sample seeds for a batch of {shape[0]}")
        return torch.stack([torch.randn(tuple(shape[1:]), generator=g) for g in self.generators]).to(device)


Noise = torch.Generator | SampleNoise | None


def noise_source(seed: int | Sequence[int] | None, device: torch.device | str) -> Noise:
    """What a sampling run draws from: nothing given (the global RNG), one seed (one generator on ``device``
    for the batch) or one seed per sample (:class:`SampleNoise`)."""
    if seed is None:
        return None
    if isinstance(seed, (int, np.integer)):
        return torch.Generator(device=device).manual_seed(int(seed))
    return SampleNoise(seed)


def _randn(shape: Sequence[int], device: torch.device | str | None, generator: Noise) -> Tensor:
    if isinstance(generator, SampleNoise):
        return generator.randn(shape, device)
    return torch.randn(tuple(shape), device=device, generator=generator)



def _prepare(shape, schedule, steps, noise, impute, device, generator, spacing="uniform", warp=None):
    spaced = schedule.respace(steps, spacing)
    if noise is not None:
        if tuple(noise.shape) != tuple(shape):
            raise InputError("sampler", f"noise must be {tuple(shape)}, got {tuple(noise.shape)}")
        x = noise.to(device=device, dtype=torch.float32)
    else:
        x = _randn(shape, device, generator)
    for constraint in (impute, warp):
        if constraint is not None:
            constraint.check(tuple(shape))
    return spaced, x


def _reverse_steps(spaced: DiffusionSchedule, desc: str, progress: bool):
    """The respaced step indices ``T'-1 .. 0`` in sampling order, behind a tqdm bar named ``desc``."""
    return tqdm(range(spaced.num_timesteps - 1, -1, -1), desc=desc, disable=not progress, leave=False)


def _x0_at(denoise_fn: DenoiseFn, x: Tensor, spaced: DiffusionSchedule, i: int, cond: Any,
           impute: Imputation | None, warp: KeyframeWarp | StartAnchor | None = None) -> Tensor:
    """x̂0 ``(B, T, F)`` float32 at respaced step ``i``, the denoiser called with that step's original
    timestep, warped through the keyframes when ``warp`` is given, then with the keyframes imposed when
    ``impute`` is given (every sampler's first move per step; warping first, so that imputation's
    pasted keyframes do not hide the offset from the frames between them)."""
    t = torch.full((x.shape[0],), int(spaced.timestep_map[i]), device=x.device, dtype=torch.long)
    x0 = denoise_fn(x, t, cond).float()
    if warp is not None:
        x0 = warp.apply(x0)
    return x0 if impute is None else impute.apply(x0)


def sampling_region(device: torch.device, autocast_dtype: torch.dtype | None, grad: bool = False) -> contextlib.ExitStack:
    """inference_mode, or no_grad + one autocast region spanning the loop (see the module doc); with ``grad``
    autograd stays on (only the autocast region, if any), so the sample is differentiable in ``noise``."""
    stack = contextlib.ExitStack()
    if grad:
        if autocast_dtype is not None:
            stack.enter_context(torch.autocast(device.type, dtype=autocast_dtype))
    elif autocast_dtype is None:
        stack.enter_context(torch.inference_mode())
    else:
        stack.enter_context(torch.no_grad())
        stack.enter_context(torch.autocast(device.type, dtype=autocast_dtype))
    return stack


def p_sample_loop(
    denoise_fn: DenoiseFn, shape: tuple[int, ...], schedule: DiffusionSchedule, *, cond: Any = None,
    steps: int | None = None, spacing: str = "uniform", impute: Imputation | None = None,
    warp: KeyframeWarp | StartAnchor | None = None, noise: Tensor | None = None, generator: Noise = None,
    device: torch.device | str | None = None, autocast_dtype: torch.dtype | None = None, progress: bool = True,
    grad: bool = False,
) -> Tensor:
    """Ancestral DDPM sampling (MDM's ``p_sample_loop``, ``clip_denoised=False``).

    Args:
        denoise_fn: ``(x_t, t, cond) -> x̂0``.
        shape: ``(B, T, F)`` of the sample.
        schedule: the trained schedule; ``steps`` respaces it (``None``: every trained step), at the
            timesteps ``spacing`` places (:data:`~sceneadapt.diffusion.schedule.SPACINGS`; ``uniform``: MDM's).
        cond: passed to ``denoise_fn`` unchanged (stacked per-term conditions for guidance).
        impute: keyframes imposed on every x̂0 (MDM's inbetweening baseline).
        warp: keyframes every x̂0 is warped through before imputation (:class:`KeyframeWarp`), or the
            start anchor (:class:`StartAnchor`, which holds the run's keyframe warp if it has one).
        noise: ``x_T`` to start from (default: drawn with ``generator``).
        generator: a ``torch.Generator`` for the batch or a :class:`SampleNoise` (one stream per sample).
        autocast_dtype: e.g. ``torch.bfloat16`` to run the denoiser under autocast on CPU or GPU.
        progress: show a tqdm bar.
        grad: run with autograd on (noise optimisation, :mod:`~sceneadapt.diffusion.noise_opt`): the sample
            is differentiable in ``noise`` and in the denoiser's parameters.

    Returns:
        ``(B, T, F)`` float32 sample ``x_0``.
    """
    spaced, x = _prepare(shape, schedule, steps, noise, impute, device, generator, spacing, warp)
    with sampling_region(x.device, autocast_dtype, grad):
        for i in _reverse_steps(spaced, "DDPM", progress):
            x0 = _x0_at(denoise_fn, x, spaced, i, cond, impute, warp)
            mean, _, log_var = spaced.q_posterior_mean_variance(x0, x, i)  # i: one step for the batch
            if i > 0:
                x = mean + math.exp(0.5 * log_var) * _randn(x.shape, x.device, generator)
            else:
                x = mean
    return x


def ddim_sample_loop(
    denoise_fn: DenoiseFn, shape: tuple[int, ...], schedule: DiffusionSchedule, *, cond: Any = None,
    steps: int | None = None, spacing: str = "uniform", eta: float = 0.0, impute: Imputation | None = None,
    warp: KeyframeWarp | StartAnchor | None = None, noise: Tensor | None = None, generator: Noise = None,
    device: torch.device | str | None = None, autocast_dtype: torch.dtype | None = None, progress: bool = True,
    grad: bool = False,
) -> Tensor:
    """DDIM sampling (``eta = 0``: deterministic; ``eta = 1``: DDPM-like noise). Arguments as
    :func:`p_sample_loop`; returns the ``(B, T, F)`` float32 sample."""
    if not eta >= 0:
        raise InputError("sampler", f"eta must be >= 0, got {eta}")
    spaced, x = _prepare(shape, schedule, steps, noise, impute, device, generator, spacing, warp)
    with sampling_region(x.device, autocast_dtype, grad):
        for i in _reverse_steps(spaced, "DDIM", progress):
            x0 = _x0_at(denoise_fn, x, spaced, i, cond, impute, warp)
            eps = spaced.eps_from_x0(x, i, x0)
            ab, ab_prev = float(spaced.alphas_cumprod[i]), float(spaced.alphas_cumprod_prev[i])
            sigma = eta * math.sqrt((1 - ab_prev) / (1 - ab) * (1 - ab / ab_prev))
            x = math.sqrt(ab_prev) * x0 + math.sqrt(max(1 - ab_prev - sigma**2, 0.0)) * eps
            if i > 0 and eta > 0:
                x = x + sigma * _randn(x.shape, x.device, generator)
    return x


def dpmpp_2m_sample_loop(
    denoise_fn: DenoiseFn, shape: tuple[int, ...], schedule: DiffusionSchedule, *, cond: Any = None,
    steps: int | None = None, spacing: str = "uniform", impute: Imputation | None = None,
    warp: KeyframeWarp | StartAnchor | None = None, noise: Tensor | None = None, generator: Noise = None,
    device: torch.device | str | None = None, autocast_dtype: torch.dtype | None = None, progress: bool = True,
    grad: bool = False,
) -> Tensor:
    """DPM-Solver++(2M) in the x0 (data-prediction) form: deterministic, one denoiser call per step,
    second order (module docstring). Arguments as :func:`p_sample_loop`; returns ``(B, T, F)`` float32."""
    spaced, x = _prepare(shape, schedule, steps, noise, impute, device, generator, spacing, warp)
    ab, ab_prev = spaced.alphas_cumprod, spaced.alphas_cumprod_prev
    x0_prev, h_prev = None, 0.0
    with sampling_region(x.device, autocast_dtype, grad):
        for i in _reverse_steps(spaced, "DPM++2M", progress):
            x0 = _x0_at(denoise_fn, x, spaced, i, cond, impute, warp)
            if i == 0:  # σ = 0 next: the ODE ends at the (imputed) x0 prediction, as DDIM's last step does
                x = x0
                break
            a, s = math.sqrt(float(ab[i])), math.sqrt(1.0 - float(ab[i]))
            a_next, s_next = math.sqrt(float(ab_prev[i])), math.sqrt(1.0 - float(ab_prev[i]))
            h = math.log(a_next / s_next) - math.log(a / s)  # λ_{i-1} − λ_i > 0
            d = x0
            if x0_prev is not None and i > 1:  # second-order multistep correction from the previous x̂0
                r = h_prev / h
                d = (1.0 + 0.5 / r) * x0 - (0.5 / r) * x0_prev
            x = (s_next / s) * x - (a_next * math.expm1(-h)) * d
            x0_prev, h_prev = x0, h
    return x


@dataclass(frozen=True, eq=False)
class SamplingOptions:
    """How one sampling run goes: what a stage's ``sample`` takes besides its conditions and lengths.

    Args:
        steps, sampler, spacing: ``steps`` respaced steps of ``sampler`` (:data:`SAMPLERS`) placed by
            ``spacing`` (:data:`~sceneadapt.diffusion.schedule.SPACINGS`); default the sampler quality table's
            choice (:func:`~sceneadapt.diffusion.sampler_quality.default_sampling`). eta: DDIM's η (0: deterministic).
        w_t, w_s: text and scene guidance weights (None: the model's ``sampling.w_t`` / ``w_s``).
        guidance_interval: ``(σ_lo, σ_hi)``: every guidance term only at the steps whose σ lies in
            ``(σ_lo, σ_hi]``, the conditional term alone elsewhere (None: every step; Kynkäänniemi et al. 2024).
        keyframe_warp: none | root | all: every x̂0 of a run with keyframes warped through them (:class:`KeyframeWarp`).
        anchor_start: every x̂0 of a sample whose frame 0 is not a keyframe moved to the canonical start
            pose (:class:`StartAnchor`; None: the model's ``sampling.anchor_start``).
        seed: one int (one generator for the batch), one per sample (:class:`SampleNoise`: each sample's
            noise its own, whatever shares its batch) or None (the global RNG). noise: ``x_T (B, T, F)``
            to start from instead of drawing it.
        autocast_dtype: e.g. ``torch.bfloat16``: the denoiser under one autocast region (module docstring).
        progress: a tqdm bar over the steps.
        grad: autograd on through the loop (the sample differentiable in ``noise``; noise optimisation).
    """

    steps: int = field(default_factory=lambda: default_sampling().steps)
    sampler: str = field(default_factory=lambda: default_sampling().sampler)
    spacing: str = field(default_factory=lambda: default_sampling().spacing)
    eta: float = 0.0
    w_t: float | None = None
    w_s: float | None = None
    guidance_interval: tuple[float, float] | None = None
    keyframe_warp: str = "none"
    anchor_start: bool | None = None
    seed: int | Sequence[int] | None = None
    noise: Tensor | None = None
    autocast_dtype: torch.dtype | None = None
    progress: bool = True
    grad: bool = False

    def but(self, **changes: Any) -> "SamplingOptions":
        """A copy with ``changes`` (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)


def sample_loop(sampler: str, denoise_fn: DenoiseFn, shape: tuple[int, ...], schedule: DiffusionSchedule, *,
                eta: float = 0.0, **kw: Any) -> Tensor:
    """Run the loop named ``sampler`` (:data:`SAMPLERS`); ``eta`` is DDIM's, the others take none.
    Keyword arguments as :func:`p_sample_loop`; returns the ``(B, T, F)`` float32 sample."""
    check_sampler(sampler)
    if sampler == "ddim":
        return ddim_sample_loop(denoise_fn, shape, schedule, eta=eta, **kw)
    if sampler == "ddpm":
        return p_sample_loop(denoise_fn, shape, schedule, **kw)
    return dpmpp_2m_sample_loop(denoise_fn, shape, schedule, **kw)
