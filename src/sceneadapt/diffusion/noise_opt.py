"""Diffusion noise optimisation (DNO; Karunratanakul et al. 2024): a motion that meets a loss, found by
optimising the starting noise ``x_T`` of a deterministic sampler instead of the network.

The sampler is DDIM with η = 0 over a few respaced steps (text guidance inside every step, as in plain
sampling), run with autograd on (``SamplingOptions.grad``), so a loss on the sample reaches ``x_T`` through
the whole chain. Per iteration: the sample from the current noise, its loss per sample (the criterion's
terms, e.g. scene penetration and a goal, plus the decorrelation penalty and, optionally, the distance to
the starting noise), the gradient w.r.t. the noise divided by its norm per sample (every sample moves at the
learning rate, whatever its loss's scale), one Adam step at a learning rate warmed up linearly and decayed
along a cosine. The decorrelation penalty keeps the noise looking like noise: without it the optimiser is
free to put structure along time into ``x_T`` that the denoiser was never trained to see. The final motion
is sampled again from the optimised noise (no autograd). docs/sampling.md, "Noise optimisation (DNO)".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import torch
from torch import Tensor
from tqdm.auto import tqdm

from sceneadapt.config import Config, at_least
from sceneadapt.diffusion.samplers import SampleNoise, SamplingOptions, noise_source

Criterion = Callable[[Tensor], dict[str, Tensor]]  # sample (B, T, F) -> named loss terms, each (B,)


@dataclass(frozen=True)
class NoiseOptConfig(Config):
    """How one noise optimisation goes (defaults: the public DNO code's).

    Args:
        iterations: optimiser steps (each one sampling run forward and backward).
        lr: Adam's learning rate; warm_up: steps of linear warm-up from 0; cosine_decay: then a cosine from
            the full rate at step 0 to 0 at the last step (the factor is their product).
        normalise_gradient: the gradient divided by its L2 norm per sample before the step.
        decorrelation_weight: weight of :func:`decorrelation_penalty`; decorrelation_min_length: the
            coarsest time length it pools down to.
        ddim_steps: the deterministic DDIM sampler's respaced steps.
        margin: metres: a joint closer to the scene than this is penalised (``relu(margin − sdf)``).
        goal_weight: weight of the final root's distance to a goal (0: no goal term).
        start_weight: weight of the noise's L2 distance to its starting value (0: none).
    """

    # the optimiser
    iterations: int = 500
    lr: float = 5e-2
    warm_up: int = 50
    cosine_decay: bool = True
    normalise_gradient: bool = True
    # the noise prior and the sampler
    decorrelation_weight: float = 1e3
    decorrelation_min_length: int = 2
    ddim_steps: int = 10
    # the losses
    margin: float = 0.0
    goal_weight: float = 0.0
    start_weight: float = 0.0

    def __post_init__(self) -> None:
        at_least("iterations", self.iterations, 1)
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr must be a finite number > 0, got {self.lr!r}")
        at_least("warm_up", self.warm_up, 0)
        at_least("decorrelation_min_length", self.decorrelation_min_length, 1)
        at_least("ddim_steps", self.ddim_steps, 1)
        for key in ("decorrelation_weight", "margin", "goal_weight", "start_weight"):
            at_least(key, getattr(self, key), 0.0)

    def lr_factor(self, step: int) -> float:
        """The learning rate's factor at ``step`` (0-based): linear warm-up times the cosine decay."""
        warm = step / self.warm_up if step < self.warm_up else 1.0
        decay = (math.cos(math.pi * step / self.iterations) + 1) / 2 if self.cosine_decay else 1.0
        return warm * decay


def decorrelation_penalty(z: Tensor, min_length: int = 2) -> Tensor:
    """``(B,)`` sum over time scales of the squared lag-1 autocorrelation of the noise ``z (B, T, F)``.

    At each scale: ``mean_{t,f}(z[t] · z[t−1])²`` with the lag taken circularly (frame 0 against the last);
    then ``z`` is averaged over pairs of frames (an odd last frame dropped) and the next scale begins, down
    to ``min_length`` frames. Independent noise gives ~0 at every scale; a slow drift along time does not.
    """
    loss = z.new_zeros(z.shape[0])
    x = z
    while True:
        loss = loss + (x * torch.roll(x, 1, dims=1)).mean(dim=tuple(range(1, x.ndim))) ** 2
        if x.shape[1] <= min_length:
            return loss
        n = x.shape[1] // 2 * 2
        x = x[:, :n].unflatten(1, (n // 2, 2)).mean(2)


def start_noise(shape: Sequence[int], seed: int | Sequence[int] | None, device: torch.device | str) -> Tensor:
    """``x_T`` as a plain sampling run with ``seed`` draws it (:func:`~sceneadapt.diffusion.samplers.noise_source`)."""
    gen = noise_source(seed, device)
    if isinstance(gen, SampleNoise):
        return gen.randn(shape, device)
    return torch.randn(tuple(shape), device=device, generator=gen)


@dataclass
class NoiseOptResult:
    """What :func:`optimise_noise` returns: the final sample ``x`` (from the optimised noise), the sample at
    iteration 0 ``x_start`` (the plain deterministic sampler's), the optimised noise ``z`` and the log: one
    dict per iteration (``iteration``, ``lr``, ``loss`` and each term, per sample) and a ``final`` one."""

    x: Tensor
    x_start: Tensor
    z: Tensor
    log: list[dict[str, Any]] = field(default_factory=list)


def _terms(criterion: Criterion, x: Tensor, z: Tensor, z0: Tensor, config: NoiseOptConfig) -> dict[str, Tensor]:
    terms = dict(criterion(x))
    if config.decorrelation_weight > 0:
        terms["decorrelation"] = config.decorrelation_weight * decorrelation_penalty(z, config.decorrelation_min_length)
    if config.start_weight > 0:
        terms["start_distance"] = config.start_weight * (z - z0).flatten(1).norm(dim=1)
    return terms


def _entry(terms: dict[str, Tensor], **head: Any) -> dict[str, Any]:
    total = sum(terms.values())
    return {**head, "loss": [round(float(v), 6) for v in total], **{k: [round(float(v), 6) for v in t] for k, t in terms.items()}}


def optimise_noise(sample: Callable[[Tensor, bool], Tensor], criterion: Criterion, z0: Tensor, config: NoiseOptConfig,
                   progress: bool = True) -> NoiseOptResult:
    """Optimise the noise ``z0 (B, T, F)`` so that ``criterion(sample(z, True))`` falls (module docstring).

    Args:
        sample: ``(noise, grad) -> x (B, T, F)``, the deterministic sampler (differentiable when ``grad``).
        criterion: ``x -> {name: (B,)}``, the loss terms, each weighted already.
        progress: a tqdm bar over the iterations, the mean loss beside it.
    """
    z0 = z0.detach()
    z = z0.clone().requires_grad_(True)
    opt = torch.optim.Adam([z], lr=config.lr)
    log: list[dict[str, Any]] = []
    x_start = None
    bar = tqdm(range(config.iterations), desc="noise optimisation", disable=not progress, leave=False)
    for step in bar:
        lr = config.lr * config.lr_factor(step)
        for group in opt.param_groups:
            group["lr"] = lr
        x = sample(z, True)
        terms = _terms(criterion, x, z, z0, config)
        total = sum(terms.values())
        # only the noise is optimised: autograd.grad leaves the network's parameters without .grad
        (grad,) = torch.autograd.grad(total.sum(), z)
        if config.normalise_gradient:
            grad = grad / grad.flatten(1).norm(dim=1).clamp_min(1e-12).view(-1, *([1] * (grad.ndim - 1)))
        z.grad = grad
        opt.step()
        if x_start is None:
            x_start = x.detach()
        log.append(_entry({k: t.detach() for k, t in terms.items()}, iteration=step, lr=lr))
        bar.set_postfix(loss=f"{float(total.detach().mean()):.4g}")
    z = z.detach()
    with torch.no_grad():
        x = sample(z, False)
        log.append(_entry(_terms(criterion, x, z, z0, config), iteration="final", lr=0.0))
    return NoiseOptResult(x=x, x_start=x_start, z=z, log=log)


def optimise_stage_noise(model: Any, conditions: Any, lengths: Tensor | Sequence[int], sampling: SamplingOptions,
                         config: NoiseOptConfig, criterion: Criterion, progress: bool = True) -> NoiseOptResult:
    """DNO on a stage's model (its ``sample``, any stage): the noise starts where ``sampling.seed`` puts a plain
    run's, the sampler is DDIM (η = 0) at ``config.ddim_steps`` with ``sampling``'s guidance otherwise.
    Returns normalised samples ``(B, T, 263)`` as ``sample`` does."""
    lengths = torch.as_tensor(lengths).reshape(-1)
    shape = (len(lengths), int(lengths.max()), int(model.mean.shape[-1]))
    z0 = start_noise(shape, sampling.seed, model.device)
    run = sampling.but(sampler="ddim", steps=config.ddim_steps, eta=0.0, seed=None, progress=False)
    return optimise_noise(lambda z, grad: model.sample(conditions, lengths, run.but(noise=z, grad=grad)), criterion, z0,
                          config, progress)


def scene_criterion(model: Any, sdfs: Sequence[Any] | None, starts: Tensor, lengths: Tensor | Sequence[int],
                    config: NoiseOptConfig, goals: Tensor | None = None) -> Criterion:
    """The scene loss of a stage's samples: each sample's joints placed at its start ``(x, z, heading)``
    (``starts (B, 3)``) in its scene, penetration against its SDF (:func:`~sceneadapt.scene.sdf.penetration_loss`,
    margin ``config.margin``; no term when ``sdfs`` is None) and, with ``goals (B, 2)`` (world x, z) and
    ``config.goal_weight``, the final root's distance to its goal."""
    from sceneadapt.scene import to_world
    from sceneadapt.scene.sdf import penetration_loss

    lengths = torch.as_tensor(lengths).reshape(-1)
    starts = torch.as_tensor(starts, dtype=torch.float32, device=model.device)

    def criterion(x: Tensor) -> dict[str, Tensor]:
        world = to_world(model.to_joints(x), starts[:, :2], starts[:, 2])  # (B, T, 22, 3)
        terms = {} if sdfs is None else {"scene": penetration_loss(world, sdfs, lengths, config.margin)}
        if goals is not None and config.goal_weight > 0:
            last = world[torch.arange(len(lengths)), lengths.to(world.device) - 1, 0][:, [0, 2]]
            terms["goal"] = config.goal_weight * (last - goals.to(last)).norm(dim=-1)
        return terms

    return criterion
