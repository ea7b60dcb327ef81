"""The one diffusion schedule: cosine ᾱ, any T, respacing, q_sample and the DDPM posterior.

Timesteps are indexed ``t = 0 .. T-1`` (``t = 0`` is the least noisy step, ``x_0`` is the data), as in
MDM / improved-diffusion. The cosine schedule (Nichol & Dhariwal 2021, MDM's ``noise_schedule='cosine'``,
docs/facts.md §2.1)::

    ᾱ(s) = cos²((s + 0.008) / 1.008 · π/2),   s = t / T ∈ [0, 1]
    β_t  = min(1 − ᾱ((t+1)/T) / ᾱ(t/T), 0.999)

The forward process (paper, Preliminaries) is ``q(x_t | x_{t-1}) = N(√(1−β_t) x_{t-1}, β_t I)``, so
``q(x_t | x_0) = N(√ᾱ_t x_0, (1−ᾱ_t) I)``. The reverse posterior ``q(x_{t-1} | x_t, x_0)`` uses the
"fixed small" variance ``β̃_t = β_t (1−ᾱ_{t-1}) / (1−ᾱ_t)`` (MDM's ``sigma_small=True``).

Respacing (for sampling with fewer steps, e.g. 50 of 1000): keep a subset ``k_0 < ... < k_{S-1}`` of
the trained timesteps and rebuild ``β_i = 1 − ᾱ_{k_i} / ᾱ_{k_{i-1}}`` so the kept ᾱ are unchanged; the
denoiser is still called with the original timestep ``k_i`` (``timestep_map``).

Coefficients are computed in float64 and handed out in float32 on the device of ``t`` (cached per
device), so a LightningModule's precision casts never touch them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

from sceneadapt.errors import InputError


def cosine_alpha_bar(s: Tensor) -> Tensor:
    """``ᾱ(s) = cos²((s + 0.008)/1.008 · π/2)`` for ``s = t/T`` in [0, 1]."""
    return torch.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2


def cosine_betas(num_timesteps: int, max_beta: float = 0.999) -> Tensor:
    """``(T,)`` float64 betas of the cosine schedule, clipped at ``max_beta``."""
    s = torch.arange(num_timesteps + 1, dtype=torch.float64) / num_timesteps
    ab = cosine_alpha_bar(s)
    return torch.clamp(1 - ab[1:] / ab[:-1], max=max_beta)


def linear_betas(num_timesteps: int, beta_start: float = 1e-4, beta_end: float = 0.02) -> Tensor:
    """``(T,)`` float64 betas of DDPM's linear schedule, rescaled to T as improved-diffusion does."""
    scale = 1000 / num_timesteps
    return torch.linspace(scale * beta_start, scale * beta_end, num_timesteps, dtype=torch.float64)


def space_timesteps(num_timesteps: int, steps: int | Sequence[int]) -> list[int]:
    """The kept timesteps: ``steps`` evenly spaced over ``[0, T-1]`` (both ends kept), or an explicit list."""
    if isinstance(steps, int):
        if not 1 <= steps <= num_timesteps:
            raise InputError("respace", f"steps must be in [1, {num_timesteps}], got {steps}")
        if steps == 1:
            return [num_timesteps - 1]
        stride = (num_timesteps - 1) / (steps - 1)
        return sorted({round(i * stride) for i in range(steps)})
    kept = sorted(set(int(k) for k in steps))
    if not kept or kept[0] < 0 or kept[-1] >= num_timesteps:
        raise InputError("respace", f"timesteps must be a non-empty subset of [0, {num_timesteps - 1}], got {list(steps)}")
    return kept


class DiffusionSchedule:
    """Betas and the coefficients derived from them; all per-timestep lookups take ``t (B,)`` long.

    Args:
        num_timesteps: T (1000 and 50 are the MDM variants).
        schedule: ``"cosine"`` (MDM) or ``"linear"`` (DDPM).
        betas: explicit ``(T,)`` betas instead (used by :meth:`respace`).
        timestep_map: ``(T,)`` original timesteps the denoiser is called with (respaced schedules).
    """

    def __init__(
        self,
        num_timesteps: int = 1000,
        schedule: str = "cosine",
        betas: Tensor | None = None,
        timestep_map: Sequence[int] | None = None,
    ):
        if betas is None:
            if num_timesteps < 1:
                raise InputError("DiffusionSchedule", f"num_timesteps must be >= 1, got {num_timesteps}")
            if schedule == "cosine":
                betas = cosine_betas(num_timesteps)
            elif schedule == "linear":
                betas = linear_betas(num_timesteps)
            else:
                raise InputError("DiffusionSchedule", f"unknown schedule {schedule!r} (cosine | linear)")
        betas = betas.to(torch.float64)
        if betas.ndim != 1 or not bool(((betas > 0) & (betas < 1)).all()):
            raise InputError("DiffusionSchedule", "betas must be a 1-D tensor with values in (0, 1)")
        self.schedule = schedule
        self.num_timesteps = T = betas.shape[0]
        self.timestep_map = torch.as_tensor(list(range(T)) if timestep_map is None else list(timestep_map), dtype=torch.long)
        self.betas = betas
        alphas = 1.0 - betas
        self.alphas_cumprod = torch.cumprod(alphas, 0)
        self.alphas_cumprod_prev = torch.cat([torch.ones(1, dtype=torch.float64), self.alphas_cumprod[:-1]])
        self.sqrt_alphas_cumprod = self.alphas_cumprod.sqrt()
        self.sqrt_one_minus_alphas_cumprod = (1.0 - self.alphas_cumprod).sqrt()
        self.sqrt_recip_alphas_cumprod = (1.0 / self.alphas_cumprod).sqrt()
        self.sqrt_recipm1_alphas_cumprod = (1.0 / self.alphas_cumprod - 1).sqrt()
        # posterior q(x_{t-1} | x_t, x_0) = N(coef1 x_0 + coef2 x_t, β̃_t), FIXED_SMALL variance
        self.posterior_variance = betas * (1.0 - self.alphas_cumprod_prev) / (1.0 - self.alphas_cumprod)
        # β̃_0 = 0; its log is clipped to β̃_1 (as improved-diffusion); t=0 adds no noise anyway
        first = self.posterior_variance[1:2] if T > 1 else self.betas[:1]
        self.posterior_log_variance_clipped = torch.log(torch.cat([first, self.posterior_variance[1:]]))
        self.posterior_mean_coef1 = betas * self.alphas_cumprod_prev.sqrt() / (1.0 - self.alphas_cumprod)
        self.posterior_mean_coef2 = (1.0 - self.alphas_cumprod_prev) * alphas.sqrt() / (1.0 - self.alphas_cumprod)
        self._device_cache: dict[tuple[torch.device, str], Tensor] = {}

    def __repr__(self) -> str:
        return f"DiffusionSchedule(num_timesteps={self.num_timesteps}, schedule={self.schedule!r})"

    # -- lookups ---------------------------------------------------------------------------------
    def extract(self, name: str, t: Tensor | int, ndim: int) -> Tensor | float:
        """``getattr(self, name)[t]`` as float32 on ``t``'s device, shaped ``(B, 1, ..., 1)`` for ``ndim``.

        An ``int`` t (one timestep for the whole batch, as in the samplers) gives a Python float,
        which broadcasts for free."""
        if isinstance(t, int):
            return float(getattr(self, name)[t])
        key = (t.device, name)
        arr = self._device_cache.get(key)
        if arr is None:
            arr = self._device_cache[key] = getattr(self, name).to(device=t.device, dtype=torch.float32)
        return arr[t].reshape(-1, *([1] * (ndim - 1)))

    def sample_timesteps(self, batch_size: int, device: torch.device | str | None = None,
                         generator: torch.Generator | None = None) -> Tensor:
        """``(B,)`` uniform training timesteps in ``[0, T-1]`` (MDM's uniform sampler)."""
        return torch.randint(0, self.num_timesteps, (batch_size,), device=device, generator=generator)

    # -- forward process ---------------------------------------------------------------------------
    def q_sample(self, x0: Tensor, t: Tensor | int, noise: Tensor | None = None) -> Tensor:
        """Draw ``x_t ~ q(x_t | x_0) = √ᾱ_t x_0 + √(1−ᾱ_t) ε`` for ``x0 (B, ...)``, ``t (B,)``."""
        if noise is None:
            noise = torch.randn_like(x0)
        n = x0.ndim
        return self.extract("sqrt_alphas_cumprod", t, n) * x0 + self.extract("sqrt_one_minus_alphas_cumprod", t, n) * noise

    # -- reverse process ---------------------------------------------------------------------------
    def q_posterior_mean_variance(self, x0: Tensor, x_t: Tensor, t: Tensor | int) -> tuple:
        """Mean, variance and clipped log-variance of ``q(x_{t-1} | x_t, x_0)``; each ``(B, ...)``-broadcastable."""
        n = x_t.ndim
        mean = self.extract("posterior_mean_coef1", t, n) * x0 + self.extract("posterior_mean_coef2", t, n) * x_t
        return mean, self.extract("posterior_variance", t, n), self.extract("posterior_log_variance_clipped", t, n)

    def eps_from_x0(self, x_t: Tensor, t: Tensor | int, x0: Tensor) -> Tensor:
        """The noise ``ε`` implied by an ``x0`` prediction: ``(x_t/√ᾱ_t − x0) / √(1/ᾱ_t − 1)``."""
        n = x_t.ndim
        return (self.extract("sqrt_recip_alphas_cumprod", t, n) * x_t - x0) / self.extract("sqrt_recipm1_alphas_cumprod", t, n)

    # -- respacing ---------------------------------------------------------------------------------
    def respace(self, steps: int | Sequence[int] | None) -> "DiffusionSchedule":
        """A schedule over a subset of this one's timesteps (``None`` or ``T``: this schedule)."""
        if steps is None or (isinstance(steps, int) and steps == self.num_timesteps):
            return self
        kept = space_timesteps(self.num_timesteps, steps)
        ab = self.alphas_cumprod[kept]
        ab_prev = torch.cat([torch.ones(1, dtype=torch.float64), ab[:-1]])
        spaced = DiffusionSchedule(betas=1.0 - ab / ab_prev, timestep_map=self.timestep_map[kept].tolist())
        spaced.schedule = f"{self.schedule}, respaced {len(kept)}/{self.num_timesteps}"
        return spaced
