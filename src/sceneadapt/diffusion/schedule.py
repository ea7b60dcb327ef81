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
denoiser is still called with the original timestep ``k_i`` (``timestep_map``). Which subset is
the ``spacing`` (:data:`SPACINGS`, docs/sampling.md "Timestep spacing"): ``uniform`` (MDM /
improved-diffusion: evenly spaced in t, both ends kept), ``quadratic`` (DDIM's "quad", Song et al.
2021: ``t_i ∝ i²``, denser at low noise), ``logsnr`` (evenly spaced in λ = log(α/σ), as DPM-Solver's
"logSNR" steps) and ``karras`` (EDM's ρ = 7 spacing in σ = √((1−ᾱ)/ᾱ), Karras et al. 2022). The last
two ramp from the trained grid's *second* noisiest step, or σ = 80 (EDM's σ_max) where that is
noisier, to its least noisy one, and the noisiest step is always kept: with the cosine schedule's
β clip at 0.999, t = T−1 sits at σ ≈ 1000 and would otherwise take most of the steps. Every spacing snaps its targets to distinct
trained timesteps, starts at T−1 and ends at 0.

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


SPACINGS = ("uniform", "quadratic", "logsnr", "karras")
"""The timestep spacings of a respaced run (the module docstring); ``uniform`` is MDM's and the default."""

KARRAS_RHO = 7.0  # EDM's ρ (Karras et al. 2022, eq. 5)
SIGMA_MAX = 80.0  # EDM's σ_max: where the logsnr / karras ramps start at the most (λ = −log σ_max)


def check_spacing(name: str, where: str = "spacing") -> str:
    """``name`` if it is one of :data:`SPACINGS`, else :class:`InputError` naming ``where``."""
    if name not in SPACINGS:
        raise InputError(where, f"must be one of {' | '.join(SPACINGS)}, got {name!r}")
    return name


def _snap(targets: Sequence[float], num_timesteps: int) -> list[int]:
    """Fractional timesteps, noisiest first, -> that many distinct integer ones (ascending): each the
    nearest one below its predecessor that leaves room for the rest, so the ends stay T−1 and 0."""
    n, out, prev = len(targets), [], num_timesteps
    for k, u in enumerate(targets):
        t = min(max(round(u), n - 1 - k), prev - 1)
        out.append(t)
        prev = t
    return out[::-1]


def _fractional_t(curve: Tensor, value: float) -> float:
    """The fractional t where the monotone per-timestep ``curve (T,)`` takes ``value`` (linear between steps)."""
    c = curve.tolist()
    decreasing = c[0] > c[-1]
    for t in range(len(c) - 1):
        a, b = c[t], c[t + 1]
        if (a - value) * (b - value) <= 0 and a != b:
            return t + (value - a) / (b - a)
    return 0.0 if (value >= c[0]) == decreasing else float(len(c) - 1)


def space_timesteps(num_timesteps: int, steps: int | Sequence[int], spacing: str = "uniform",
                    alphas_cumprod: Tensor | None = None) -> list[int]:
    """The kept timesteps (ascending): ``steps`` of ``[0, T-1]`` placed by ``spacing`` (both ends kept;
    ``logsnr`` / ``karras`` need the trained ``alphas_cumprod (T,)``), or an explicit list."""
    if isinstance(steps, int):
        if not 1 <= steps <= num_timesteps:
            raise InputError("respace", f"steps must be in [1, {num_timesteps}], got {steps}")
        check_spacing(spacing, "respace")
        T, n = num_timesteps, steps
        if n == 1:
            return [T - 1]
        if spacing == "uniform":
            stride = (T - 1) / (n - 1)
            return sorted({round(i * stride) for i in range(n)})
        if spacing == "quadratic":
            return _snap([(T - 1) * ((n - 1 - i) / (n - 1)) ** 2 for i in range(n)], T)
        if alphas_cumprod is None or alphas_cumprod.shape[0] != T:
            raise InputError("respace", f"{spacing} spacing needs the schedule's {T} alphas_cumprod")
        if n == 2 or T < 3:
            return _snap([T - 1, 0.0], T)
        ab = alphas_cumprod.double()
        if spacing == "logsnr":
            curve = 0.5 * torch.log(ab / (1 - ab))  # λ, increasing as t decreases
            hi, lo = max(float(curve[T - 2]), -math.log(SIGMA_MAX)), float(curve[0])
            values = [hi + (lo - hi) * i / (n - 2) for i in range(n - 1)]
        else:  # karras: σ_i = (σ_max^{1/ρ} + i/(n−2) (σ_min^{1/ρ} − σ_max^{1/ρ}))^ρ
            curve = ((1 - ab) / ab).sqrt()
            a, b = min(float(curve[T - 2]), SIGMA_MAX) ** (1 / KARRAS_RHO), float(curve[0]) ** (1 / KARRAS_RHO)
            values = [(a + (b - a) * i / (n - 2)) ** KARRAS_RHO for i in range(n - 1)]
        return _snap([T - 1.0] + [_fractional_t(curve, v) for v in values], T)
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
    def respace(self, steps: int | Sequence[int] | None, spacing: str = "uniform") -> "DiffusionSchedule":
        """A schedule over a subset of this one's timesteps placed by ``spacing`` (:data:`SPACINGS`;
        ``None`` or ``T`` steps: this schedule)."""
        if steps is None or (isinstance(steps, int) and steps == self.num_timesteps):
            return self
        kept = space_timesteps(self.num_timesteps, steps, spacing, self.alphas_cumprod)
        ab = self.alphas_cumprod[kept]
        ab_prev = torch.cat([torch.ones(1, dtype=torch.float64), ab[:-1]])
        spaced = DiffusionSchedule(betas=1.0 - ab / ab_prev, timestep_map=self.timestep_map[kept].tolist())
        spaced.schedule = f"{self.schedule}, respaced {len(kept)}/{self.num_timesteps}"
        return spaced
