"""What the denoiser network outputs, and its conversion to the x0 prediction everything else reads.

Two parameterisations of ``x̂0 = D(x_t, t)``:

- ``"x0"`` (MDM's ``predict_xstart=True``, the paper's; the default): the network output *is* x̂0,
  ``D(x_t, t) = F(x_t, t)``.
- ``"edm"``: EDM-style preconditioning (Karras et al. 2022, "Elucidating the design space", eq. 7,
  Table 1) written in the variance-preserving coordinates of :class:`DiffusionSchedule`, with
  ``a = √ᾱ_t``, ``s = √(1−ᾱ_t)`` and σ_d the data's standard deviation::

      D(x_t, t) = c_skip(t) · x_t + c_out(t) · F(c_in(t) · x_t, t)
      c_skip = σ_d² a / (s² + σ_d² a²)
      c_out  = σ_d s / √(s² + σ_d² a²)
      c_in   = 1 / √(s² + σ_d² a²)

  These are EDM's c_skip/c_out/c_in for ``σ = s/a`` applied to ``x_t / a``. At low noise c_skip → 1
  and c_out → 0, so the identity is free: a network that is still far from converged cannot move a
  nearly clean input much, which is what an x0-predictor gets wrong at CPU scale (benchmarks/RESULTS.md,
  the Stage 0 low-noise root bias). At high noise c_skip → 0 and c_out → 1: the x0 form again. With
  σ_d = 1 (std-normalised features) c_in = 1 and ``D = a x_t + s F``: v-prediction (Salimans & Ho
  2022) up to the sign of F.

The conversion happens inside the stage module's x0 function, before the losses, guidance,
imputation, CaKey's keyframes and SceneCo's scene: the samplers and the rest only ever see x̂0.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from sceneadapt.diffusion.schedule import DiffusionSchedule
from sceneadapt.errors import InputError

PARAMETERISATIONS = ("x0", "edm")


class Parameterisation:
    """The coefficients of one parameterisation over a trained schedule (indexed by the original t).

    Args:
        kind: ``"x0"`` or ``"edm"`` (module docstring).
        schedule: the *trained* schedule (the samplers call the denoiser with its timesteps).
        sigma_data: σ_d of the (normalised) data, > 0; only ``"edm"`` reads it.
    """

    def __init__(self, kind: str, schedule: DiffusionSchedule, sigma_data: float = 1.0):
        if kind not in PARAMETERISATIONS:
            raise InputError("parameterisation", f"must be one of {' | '.join(PARAMETERISATIONS)}, got {kind!r}")
        if not sigma_data > 0:
            raise InputError("sigma_data", f"must be > 0, got {sigma_data}")
        self.kind, self.sigma_data = kind, float(sigma_data)
        a = schedule.sqrt_alphas_cumprod  # float64 (T,)
        s = schedule.sqrt_one_minus_alphas_cumprod
        sd = self.sigma_data
        norm = (s**2 + sd**2 * a**2).sqrt()
        self._coef = {  # float64 (T,) each; handed out in float32 on t's device
            "c_skip": sd**2 * a / norm**2,
            "c_out": sd * s / norm,
            "c_in": 1.0 / norm,
        }
        self._cache: dict[tuple[torch.device, str], Tensor] = {}

    def __repr__(self) -> str:
        return f"Parameterisation({self.kind!r}, sigma_data={self.sigma_data})"

    def signature(self) -> dict[str, object]:
        """What a network's weights depend on: adapters trained on one base refuse another."""
        return {"parameterisation": self.kind} if self.kind == "x0" else {"parameterisation": self.kind, "sigma_data": self.sigma_data}

    def coefficient(self, name: str, t: Tensor, ndim: int) -> Tensor:
        """``c_skip``/``c_out``/``c_in`` at ``t (B,)`` as float32 ``(B, 1, ..., 1)`` for ``ndim``."""
        key = (t.device, name)
        arr = self._cache.get(key)
        if arr is None:
            arr = self._cache[key] = self._coef[name].to(device=t.device, dtype=torch.float32)
        return arr[t].reshape(-1, *([1] * (ndim - 1)))

    def x0(self, network: Callable[[Tensor], Tensor], x_t: Tensor, t: Tensor) -> Tensor:
        """``x̂0 (B, T, F)`` from ``network(input (B, T, F)) -> output (B, T, F)`` at ``x_t``, ``t (B,)``."""
        if self.kind == "x0":
            return network(x_t)
        n = x_t.ndim
        out = network(self.coefficient("c_in", t, n) * x_t)
        return self.coefficient("c_skip", t, n) * x_t + self.coefficient("c_out", t, n) * out

    def output_from_x0(self, x_t: Tensor, t: Tensor, x0: Tensor) -> Tensor:
        """The network output that yields ``x0``: the inverse of :meth:`x0` (its training target)."""
        if self.kind == "x0":
            return x0
        n = x_t.ndim
        return (x0 - self.coefficient("c_skip", t, n) * x_t) / self.coefficient("c_out", t, n)
