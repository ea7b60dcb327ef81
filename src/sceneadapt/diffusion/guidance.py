"""Classifier-free guidance on the x0 prediction: the one place guidance terms are combined.

A guidance is a list of *terms*, each one denoiser evaluation under its own conditions, and one
weight per term after the first. Term 0 is the base (every condition null)::

    x̂0 = D_0 + Σ_k w_k (D_k − D_0)

- text CFG (MDM, docs/facts.md §2.2): terms ``("null", "text")``,
  ``x̂0 = D(∅) + w (D(T) − D(∅))``;
- the paper's dual CFG (§"Sampling"): terms ``("null", "text", "scene")``,
  ``x̂0 = D(∅,∅) + w_t (D(T,∅) − D(∅,∅)) + w_s (D(∅,S) − D(∅,∅))``.

All K terms of a step go through the backbone in ONE call on a batch of K·B: the caller stacks the
per-term conditions once, before the sampling loop, term-major (rows ``k·B .. k·B+B-1`` hold term k),
and :class:`GuidedDenoiser` repeats ``x_t`` and ``t`` K times per step and splits the result. It
knows nothing of what the conditions are, so a stage module's ``model_fn`` can enter its adapter
context (e.g. ``handle.conditions(t=t, scene=..., ...)`` with the stacked scene tokens) around the
single batched backbone call. Typical text CFG with MDM::

    cond = stack_conditions([
        {"text_emb": text_emb, "uncond": torch.ones(B, dtype=torch.bool), "pad_mask": pad_mask},   # D(∅)
        {"text_emb": text_emb, "uncond": torch.zeros(B, dtype=torch.bool), "pad_mask": pad_mask},  # D(T)
    ])
    def model_fn(x, t, c):  # one call, batch 2B
        return mdm(x, t, c["text_emb"], c["pad_mask"], uncond=c["uncond"])
    denoise_fn = GuidedDenoiser(model_fn, Guidance.text(2.5))
    x0 = ddim_sample_loop(denoise_fn, (B, T, 263), schedule, cond=cond)

Guidance on an interval of noise levels (Kynkäänniemi et al. 2024, "Applying guidance in a limited
interval improves sample and distribution quality in diffusion models"): given ``guided_timesteps``,
a step at any other timestep evaluates only the conditional term (:attr:`Guidance.solo_term`, the
text term ``D(T)`` / ``D(T,∅)``; the paper's model is never trained on text and scene together, so
there is no ``D(T,S)`` to call) and returns it unguided: one term's rows instead of K.
:attr:`GuidedDenoiser.term_evals` counts the term evaluations per sample row of a run.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from sceneadapt.errors import InputError

ModelFn = Callable[[Tensor, Tensor, Any], Tensor]
"""``model_fn(x_t (K·B, T, F), t (K·B,), cond) -> x0 (K·B, T, F)``: one batched denoiser call."""

_WEIGHT_NAMES = {"text": "w_t", "scene": "w_s"}


def _check_weight(name: str, w: float | Tensor) -> None:
    if isinstance(w, Tensor):
        ok = bool(torch.isfinite(w).all()) and bool((w >= 0).all())
        shown = w.tolist() if w.numel() <= 8 else f"tensor of shape {tuple(w.shape)}"
    else:
        ok = isinstance(w, (int, float)) and math.isfinite(w) and w >= 0
        shown = w
    if not ok:
        raise InputError("guidance", f"{name} must be a finite number >= 0, got {shown}")


@dataclass(frozen=True)
class Guidance:
    """Which terms a step evaluates (in stacking order) and the weight of each non-base term.

    Weights are floats or per-sample ``(B,)`` tensors (MDM's ``y['scale']``); they must be finite
    and >= 0 (``InputError`` otherwise, naming ``w_t`` / ``w_s``).
    """

    terms: tuple[str, ...]
    weights: tuple[float | Tensor, ...] = ()

    def __post_init__(self) -> None:
        if not self.terms or len(self.weights) != len(self.terms) - 1:
            raise InputError("guidance", f"need one weight per term after the first: terms {self.terms}, "
                                         f"{len(self.weights)} weights")
        for term, w in zip(self.terms[1:], self.weights):
            _check_weight(_WEIGHT_NAMES.get(term, f"weight of term {term!r}"), w)

    @classmethod
    def conditional(cls) -> "Guidance":
        """No guidance: one term, the conditional prediction itself (K = 1)."""
        return cls(("cond",))

    @classmethod
    def text(cls, w_t: float | Tensor) -> "Guidance":
        """Text CFG ``D(∅) + w_t (D(T) − D(∅))`` (K = 2; MDM's ``guidance_param``, 2.5 by default)."""
        return cls(("null", "text"), (w_t,))

    @classmethod
    def dual(cls, w_t: float | Tensor, w_s: float | Tensor) -> "Guidance":
        """The paper's dual CFG (K = 3): terms ``(∅,∅)``, ``(T,∅)``, ``(∅,S)``."""
        return cls(("null", "text", "scene"), (w_t, w_s))

    @property
    def num_terms(self) -> int:
        return len(self.terms)

    @property
    def solo_term(self) -> int:
        """The term evaluated alone outside a guidance interval: ``text`` when there is one, else the last."""
        return self.terms.index("text") if "text" in self.terms else len(self.terms) - 1


def combine_guidance(pred: Tensor, guidance: Guidance) -> Tensor:
    """``pred (K·B, ...)`` stacked term-major -> ``x̂0 (B, ...) = D_0 + Σ_k w_k (D_k − D_0)``."""
    K = guidance.num_terms
    if pred.shape[0] % K:
        raise InputError("guidance", f"stacked batch {pred.shape[0]} is not a multiple of {K} terms")
    B = pred.shape[0] // K
    per_term = pred.unflatten(0, (K, B))  # (K, B, ...)
    base = per_term[0]
    out = base
    for k, w in enumerate(guidance.weights, start=1):
        if isinstance(w, Tensor):
            if w.numel() not in (1, B):
                raise InputError("guidance", f"per-sample weight of term {guidance.terms[k]!r} has {w.numel()} "
                                             f"entries for a batch of {B}")
            w = w.to(device=pred.device, dtype=pred.dtype).reshape(-1, *([1] * (pred.ndim - 1)))
        out = out + w * (per_term[k] - base)
    return out


def stack_conditions(per_term: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Stack K per-term condition dicts (same keys) into one dict of ``(K·B, ...)`` tensors, term-major.

    Tensors are concatenated along dim 0; ``None`` must be ``None`` in every term and stays ``None``;
    any other value (a flag, a string) must be equal across terms and is passed through.
    """
    if not per_term:
        raise InputError("guidance", "stack_conditions needs at least one term")
    keys = set(per_term[0])
    for k, d in enumerate(per_term):
        if set(d) != keys:
            raise InputError("guidance", f"term {k} has condition keys {sorted(d)}, term 0 has {sorted(keys)}")
    out: dict[str, Any] = {}
    for key in per_term[0]:
        vals = [d[key] for d in per_term]
        if all(isinstance(v, Tensor) for v in vals):
            out[key] = torch.cat(vals, dim=0)
        elif all(v is None for v in vals) or all(v == vals[0] for v in vals):
            out[key] = vals[0]
        else:
            raise InputError("guidance", f"condition {key!r} differs across terms but is not a tensor in every term")
    return out


CPU_TOKENS_PER_CALL = 4096
"""On CPU, the most frame tokens (rows × frames) one backbone call runs: a larger stacked batch is
evaluated in row chunks. Measured on a 2-core AMD EPYC (32 MiB L3), MDM size, 196 frames, 1 thread:
92–94 ms per row at 8–16 rows, 107 at 32, 124 at 96, because the per-block activations of a large
batch no longer fit the last-level cache and the element-wise ops (layer norms, residual adds, the
attention's packed-projection copies) become memory-bound (benchmarks/RESULTS.md, "Sampling")."""


class GuidedDenoiser:
    """``denoise_fn(x_t (B, ...), t (B,), cond) -> x̂0 (B, ...)`` for the samplers.

    ``cond`` is the already-stacked ``(K·B, ...)`` condition object (see :func:`stack_conditions`),
    passed to ``model_fn`` together with ``x_t`` and ``t`` repeated K times, in one call; on CPU a
    stacked batch of more than ``tokens_per_call`` frame tokens is evaluated in row chunks that
    never straddle two terms (every tensor of a ``Mapping`` cond with a leading ``K·B`` dimension is
    sliced alike, once per run, so the adapters' static cache sees the same slices at every step).
    Rows are independent, so the result is the one-call result to float tolerance.

    ``guided_timesteps`` (original timesteps; None: every step) limits guidance to an interval: at
    other timesteps only :attr:`Guidance.solo_term` is evaluated (the module docstring).
    """

    def __init__(self, model_fn: ModelFn, guidance: Guidance, tokens_per_call: int | None = None,
                 guided_timesteps: Collection[int] | None = None):
        self.model_fn = model_fn
        self.guidance = guidance
        self.tokens_per_call = tokens_per_call  # None: CPU_TOKENS_PER_CALL on CPU, one call elsewhere
        self.guided_timesteps = None if guided_timesteps is None else frozenset(int(t) for t in guided_timesteps)
        self.term_evals = 0  # term evaluations per sample row so far (K per guided step, 1 per solo step)
        self._pieces: dict[int, tuple[Any, int, list[tuple[int, int, Any]]]] = {}  # per term count: (cond, chunk, pieces)
        self._solo: tuple[Any, Any] | None = None  # (stacked cond, its solo term's rows)

    def _chunk_rows(self, x_t: Tensor, K: int) -> int:
        """Rows per backbone call: all ``K·B``, or a divisor-friendly share of one term's ``B``."""
        B = x_t.shape[0]
        budget = self.tokens_per_call if self.tokens_per_call is not None else (
            CPU_TOKENS_PER_CALL if x_t.device.type == "cpu" else None)
        frames = x_t.shape[1] if x_t.ndim > 1 else 1
        if budget is None or K * B * frames <= budget:
            return K * B
        most = max(1, budget // frames)
        per_term = -(-B // most)  # pieces per term
        return -(-B // per_term)

    def _split(self, cond: Any, rows: int, chunk: int, K: int) -> list[tuple[int, int, Any]]:
        cached = self._pieces.get(K)
        if cached is not None and cached[0] is cond and cached[1] == chunk:
            return cached[2]
        B = rows // K
        bounds = [(k * B + a, k * B + min(a + chunk, B)) for k in range(K) for a in range(0, B, chunk)]
        pieces = [(a, b, _rows_of(cond, rows, a, b)) for a, b in bounds]
        self._pieces[K] = (cond, chunk, pieces)  # holding cond keeps its id from being reused
        return pieces

    def _solo_cond(self, cond: Any, B: int) -> Any:
        """The solo term's rows of the stacked ``cond``, sliced once per run (the same objects at every step)."""
        if self._solo is None or self._solo[0] is not cond:
            k = self.guidance.solo_term
            self._solo = (cond, None if cond is None else _rows_of(cond, self.guidance.num_terms * B, k * B, (k + 1) * B))
        return self._solo[1]

    def _evaluate(self, x_t: Tensor, t: Tensor, cond: Any, K: int) -> Tensor:
        """``model_fn`` on ``x_t``, ``t`` repeated for ``K`` stacked terms: one call or row chunks -> ``(K·B, ...)``."""
        x_k = x_t.repeat(K, *([1] * (x_t.ndim - 1))) if K > 1 else x_t
        t_k = t.repeat(K) if K > 1 else t
        chunk = self._chunk_rows(x_t, K)
        self.term_evals += K
        if chunk < x_k.shape[0] and (cond is None or isinstance(cond, Mapping)):
            pieces = self._split({} if cond is None else cond, x_k.shape[0], chunk, K)
            return torch.cat([self.model_fn(x_k[a:b], t_k[a:b], None if cond is None else c) for a, b, c in pieces])
        return self.model_fn(x_k, t_k, cond)

    def __call__(self, x_t: Tensor, t: Tensor, cond: Any = None) -> Tensor:
        K = self.guidance.num_terms
        if isinstance(cond, Mapping):
            for key, v in cond.items():
                if isinstance(v, Tensor) and v.ndim and v.shape[0] != K * x_t.shape[0]:
                    raise InputError("guidance", f"stacked condition {key!r} has batch {v.shape[0]}, expected "
                                                 f"{K} terms x {x_t.shape[0]} = {K * x_t.shape[0]}")
        if K > 1 and self.guided_timesteps is not None and int(t[0]) not in self.guided_timesteps:
            if not isinstance(cond, Mapping) and cond is not None:
                raise InputError("guidance", "a guidance interval needs the stacked conditions as a mapping (or None)")
            return self._evaluate(x_t, t, self._solo_cond(cond, x_t.shape[0]), 1)  # outside: the conditional term alone
        pred = self._evaluate(x_t, t, cond, K)
        return pred if K == 1 else combine_guidance(pred, self.guidance)


def check_interval(interval: Sequence[float] | None, where: str = "guidance_interval") -> tuple[float, float] | None:
    """``(σ_lo, σ_hi)`` as floats with ``0 <= σ_lo < σ_hi`` (σ_hi may be ``inf``), or None; else ``ValueError``."""
    if interval is None:
        return None
    lo, hi = (float(v) for v in interval) if len(interval) == 2 else (math.nan, math.nan)
    if not (math.isfinite(lo) and lo >= 0 and hi > lo):
        raise ValueError(f"{where} must be [σ_lo, σ_hi] with 0 <= σ_lo < σ_hi, got {list(interval)}")
    return lo, hi


def interval_timesteps(alphas_cumprod: Tensor, timesteps: Sequence[int], interval: Sequence[float]) -> list[int]:
    """The ``timesteps`` whose noise level ``σ = √((1−ᾱ_t)/ᾱ_t)`` (EDM's σ of the VP schedule) lies in
    ``(σ_lo, σ_hi]``: where an interval-limited guidance evaluates every term."""
    lo, hi = check_interval(interval)
    ab = alphas_cumprod.double()
    return [int(t) for t in timesteps if lo < float(((1 - ab[int(t)]) / ab[int(t)]).sqrt()) <= hi]


def _rows_of(cond: Mapping[str, Any], rows: int, a: int, b: int) -> dict[str, Any]:
    """Rows ``a:b`` of every tensor of ``cond`` with a leading ``rows`` dimension; other values as they are."""
    return {key: v[a:b] if isinstance(v, Tensor) and v.ndim and v.shape[0] == rows else v for key, v in cond.items()}
