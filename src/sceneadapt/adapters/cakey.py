"""CaKey: context-aware keyframing (paper §"Stage 1: Adaptation for Inbetweening", Supp. §7, §8.B).

In every block, after self-attention, with ``a`` the activation, ``x`` the keyframe motion,
``t`` the diffusion step and ``m`` the keyframe mask::

    gamma = f_theta(x, t, a),  beta = h_phi(x, t, a)          # paper, eq. for gamma and beta
    a_hat = gamma * a + beta                                  # paper, modulation
    CaKey(a, m, x, t) = (1 - m) * a + m * a_hat               # paper, sparse modulation

applied on motion-frame positions only (the prefix/text token is never touched). ``f`` and ``h``
share one modulator whose last layer is zero-initialised and produces ``(gamma - 1, beta)``, so the
layer starts as the exact identity (Supp. §8.B). With ``sparse=True`` only keyframe rows are gathered
and modulated, so the cost scales with the number of keyframes, not the sequence length.

Sampling (inside ``handle.static_cache()``, autograd off, sparse layers) splits the modulator's
first Linear into its column blocks, ``W [x; emb(t); a] + b = (W_x x + b) + W_t emb(t) + W_a a``
(the same sums, reordered): the keyframes are fixed for a whole run, so ``W_x x + b`` is computed
once per run; ``W_t emb(t)`` depends on ``t`` alone, so it is tabulated at the run's first call over
the timesteps the sampler declared (one batched GEMM); each call then runs only ``W_a a`` and the
last Linear on the keyframe rows. Training and calls outside a scope keep the direct form above.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sceneadapt.adapters.base import Adapter, AdapterConfig, AdapterContext, TokenLayout
from sceneadapt.backbones.spec import BackboneSpec
from sceneadapt.errors import InputError


@dataclass(frozen=True)
class CaKeyConfig(AdapterConfig):
    """Switches for every row of Supplementary Table 7.

    - ``sparse``: modulate keyframes only (False: every motion frame, the table's second row)
    - ``adaptive``: the activation ``a`` is an input of the modulator
    - ``time_embedding``: an embedding of ``t`` is an input of the modulator
    - ``modulator``: ``"mlp"`` (Linear -> SiLU -> Linear, Supp. §8.B) or ``"linear"``
    - ``motion_dim``: keyframe feature size (263 for HumanML3D)
    - ``hidden``: modulator hidden width (None: the backbone width). A quarter of it streams a quarter
      of the weights per sampler call, which is what CaKey costs at small batch (docs/sampling.md)
    """

    sparse: bool = True
    adaptive: bool = True
    time_embedding: bool = True
    modulator: Literal["mlp", "linear"] = "mlp"
    motion_dim: int = 263
    hidden: int | None = None

    def __post_init__(self) -> None:
        if self.modulator not in ("mlp", "linear"):
            raise ValueError(f"CaKeyConfig.modulator must be 'mlp' or 'linear', got {self.modulator!r}")
        if self.motion_dim <= 0 or (self.hidden is not None and self.hidden <= 0):
            raise ValueError("CaKeyConfig: motion_dim and hidden must be positive")


def timestep_sinusoid(t: Tensor, dim: int, max_period: float = 10000.0) -> Tensor:
    """(B,) integer steps -> (B, dim) sinusoidal features (sin on even, cos on odd channels)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    angles = t.float()[:, None] * freqs[None]
    emb = torch.zeros(t.shape[0], dim, device=t.device)
    emb[:, 0 : 2 * half : 2] = torch.sin(angles)
    emb[:, 1 : 2 * half : 2] = torch.cos(angles)
    return emb


class CaKeyAdapter(Adapter):
    """One CaKey layer: ``(B, S, d) -> (B, S, d)``, identity at initialisation."""

    kind = "cakey"

    def __init__(self, config: CaKeyConfig, spec: BackboneSpec, block_index: int):
        super().__init__(config, spec, block_index)
        d = spec.width
        self.width = d
        if config.time_embedding:
            # the adapter's own embedding of t (sinusoid -> Linear -> SiLU), so it does not depend on
            # backbone internals; the modulator's first Linear completes the MLP on it
            self.time_embed = nn.Sequential(nn.Linear(d, d), nn.SiLU())
        # The modulator reads [x, emb(t), a]. The keyframe motion x enters its first Linear directly:
        # that layer's x-columns are the projection of x (263 -> hidden). A separate Linear in front of
        # it (for x, or at the end of the time MLP) would span the same functions with more weights
        # and cost: a linear map followed by a linear map is one linear map.
        n_in = config.motion_dim + d * (int(config.time_embedding) + int(config.adaptive))
        hidden = config.hidden or d
        out = nn.Linear(hidden if config.modulator == "mlp" else n_in, 2 * d)
        nn.init.zeros_(out.weight)  # (gamma - 1, beta) = 0: the identity at the start of adaptation
        nn.init.zeros_(out.bias)
        if config.modulator == "mlp":
            self.modulator = nn.Sequential(nn.Linear(n_in, hidden), nn.SiLU(), out)
        else:
            self.modulator = nn.Sequential(out)

    def modulation(self, x: Tensor, t_emb: Tensor | None, a: Tensor) -> tuple[Tensor, Tensor]:
        """(N, F) keyframes, (N, d) time embedding, (N, d) activation -> gamma, beta, each (N, d)."""
        parts = [x]
        if t_emb is not None:
            parts.append(t_emb)
        if self.config.adaptive:
            parts.append(a)
        gb = self.modulator(torch.cat(parts, dim=-1))
        return 1.0 + gb[:, : self.width], gb[:, self.width :]

    def _first_blocks(self) -> tuple[Tensor, Tensor | None, Tensor | None]:
        """The column blocks ``W_x, W_t, W_a`` of the modulator's first Linear (views; None if absent)."""
        w = self.modulator[0].weight
        nx, d = self.config.motion_dim, self.width
        nt = d if self.config.time_embedding else 0
        return w[:, :nx], (w[:, nx : nx + nt] if nt else None), (w[:, nx + nt :] if self.config.adaptive else None)

    def _time_rows(self, t: Tensor, dtype: torch.dtype) -> Tensor:
        """``(U,) steps -> (U, n_first)``: ``W_t emb(t)``, the time columns of the first Linear."""
        return self.time_embed(timestep_sinusoid(t, self.width).to(dtype)) @ self._first_blocks()[1].T

    def _sparse_static(self, h: Tensor, ctx: AdapterContext, layout: TokenLayout) -> Tensor:
        """The sparse layer with the per-run parts of the modulator input reused (module docstring)."""
        P = layout.prefix_tokens
        b_idx, tok_idx, x_key = ctx.static(
            f"cakey_rows_{P}", (ctx.key_mask, ctx.keyframes),
            lambda: _key_rows(ctx.key_mask, ctx.keyframes, P),
        )
        if b_idx.numel() == 0:
            return h
        params = tuple(self.parameters())
        z_x, w_a_t = ctx.static(f"cakey{self.block_index}_x_{h.dtype}", (ctx.key_mask, ctx.keyframes, *params),
                                lambda: self._keyframe_part(x_key, h.dtype))
        z = z_x if not self.config.time_embedding else z_x + self._time_part(ctx, b_idx, h.dtype, params)
        a = h[b_idx, tok_idx]
        if w_a_t is not None:
            z = torch.addmm(z, a, w_a_t)
        if self.config.modulator == "mlp":  # Linear -> SiLU -> Linear
            out_layer = self.modulator[2]
            # the (hidden, 2d) transposed weight, stored contiguous for the run: at a few keyframe rows
            # its row-major product is ~25% faster than F.linear's (measured, MKL, AVX2)
            w_out_t = ctx.static(f"cakey{self.block_index}_out_{h.dtype}", params,
                                 lambda: out_layer.weight.T.to(h.dtype).contiguous())
            z = torch.addmm(out_layer.bias.to(h.dtype), F.silu(z), w_out_t)
        d = self.width
        return h.index_put((b_idx, tok_idx), torch.addcmul(z[:, d:], 1.0 + z[:, :d], a))  # gamma * a + beta

    def _keyframe_part(self, x_key: Tensor, dtype: torch.dtype) -> tuple[Tensor, Tensor | None]:
        """``(N, n_first)`` ``W_x x + b`` of the keyframe rows, and ``W_a^T`` (a view) for the calls."""
        w_x, _, w_a = self._first_blocks()
        z_x = torch.addmm(self.modulator[0].bias.to(dtype), x_key.to(dtype), w_x.T.to(dtype))
        return z_x, (None if w_a is None else w_a.T.to(dtype))

    def _time_part(self, ctx: AdapterContext, b_idx: Tensor, dtype: torch.dtype, params: tuple[Tensor, ...]) -> Tensor:
        """``(N, n_first)`` ``W_t emb(t)`` of each keyframe row: looked up in the run's table when the
        call's steps are among the run's declared timesteps, else computed for the call's distinct steps."""
        run = ctx.run_timesteps
        if run is not None:
            rows = ctx.cached("cakey_t_rows", lambda: _table_rows(ctx, run, b_idx))
            if rows is not None:
                table = ctx.static(f"cakey{self.block_index}_t_{dtype}", (run, *params),
                                   lambda: self._time_rows(run.to(ctx.t.device), dtype))
                return table[rows]
        steps, inverse = ctx.cached("cakey_t_unique", lambda: torch.unique(ctx.t, return_inverse=True))
        return self._time_rows(steps, dtype)[inverse[b_idx]]

    def forward(self, h: Tensor, ctx: AdapterContext, layout: TokenLayout) -> Tensor:
        cfg = self.config
        if ctx.key_mask is None:
            raise InputError("conditions", "CaKey needs key_mask= (all False for no keyframes)")
        if ctx.keyframes is None:
            if ctx.cached("any_key", lambda: bool(ctx.key_mask.any())):
                raise InputError("conditions", "key_mask marks keyframes but no keyframes= were given")
            if cfg.sparse:
                return h  # text(+scene) generation: no keyframes, nothing to modulate
            B, T = ctx.key_mask.shape
            ctx = dataclasses.replace(ctx, keyframes=h.new_zeros(B, T, cfg.motion_dim))
        if ctx.keyframes.shape[-1] != cfg.motion_dim:
            raise InputError("keyframes", f"has {ctx.keyframes.shape[-1]} features per frame, CaKey expects {cfg.motion_dim}")
        if cfg.time_embedding and ctx.t is None:
            raise InputError("conditions", "CaKey with time_embedding=True needs t=")
        if cfg.sparse and ctx.static_active:
            return self._sparse_static(h, ctx, layout)
        P = layout.prefix_tokens
        d = self.width
        sinusoid = ctx.cached(f"t_sinusoid_{d}", lambda: timestep_sinusoid(ctx.t, d)) if cfg.time_embedding else None
        if cfg.sparse:
            # gather the keyframe rows only: (1 - m) * a + m * a_hat leaves every other row as it is
            b_idx, tok_idx, x_key = ctx.cached(f"key_rows_{P}", lambda: _key_rows(ctx.key_mask, ctx.keyframes, P))
            if b_idx.numel() == 0:
                return h
            t_emb = self.time_embed(sinusoid.to(h.dtype))[b_idx] if cfg.time_embedding else None
            a = h[b_idx, tok_idx]
            gamma, beta = self.modulation(x_key.to(h.dtype), t_emb, a)
            return h.index_put((b_idx, tok_idx), gamma * a + beta)
        t_emb = self.time_embed(sinusoid.to(h.dtype)) if cfg.time_embedding else None
        x = ctx.keyframes.to(h.dtype)
        # dense ablation: every motion frame is modulated; x is zero off the keyframes
        B, S, d = h.shape
        a = h[:, P:]
        T = a.shape[1]
        x = torch.where(ctx.key_mask[..., None], x, torch.zeros((), dtype=x.dtype, device=x.device))
        te = None if t_emb is None else t_emb[:, None].expand(B, T, d).reshape(B * T, d)
        gamma, beta = self.modulation(x.reshape(B * T, -1), te, a.reshape(B * T, d))
        a_hat = (gamma * a.reshape(B * T, d) + beta).reshape(B, T, d)
        return torch.cat([h[:, :P], a_hat], dim=1)


def _index_of(steps: Tensor) -> Tensor:
    """``(S,)`` distinct steps -> ``(max + 1,)`` long map: ``map[steps[i]] = i``, -1 elsewhere."""
    where = torch.full((int(steps.max()) + 1,), -1, dtype=torch.long, device=steps.device)
    where[steps] = torch.arange(steps.shape[0], device=steps.device)
    return where


def _key_rows(key_mask: Tensor, keyframes: Tensor, prefix: int) -> tuple[Tensor, Tensor, Tensor]:
    """Keyframe rows of a call: batch index, token index (prefix tokens first), keyframe ``(N, F)``."""
    b_idx, f_idx = key_mask.nonzero(as_tuple=True)
    return b_idx, f_idx + prefix, keyframes[key_mask]


def _table_rows(ctx: AdapterContext, run: Tensor, b_idx: Tensor) -> Tensor | None:
    """``(N,)`` row of the run's time table for each keyframe row, or None when a step of the call
    is not among the run's declared timesteps."""
    where = ctx.static("cakey_t_index", (run,), lambda: _index_of(run.to(ctx.t.device)))
    t = ctx.t
    if bool(((t < 0) | (t >= where.shape[0])).any()):
        return None
    pos = where[t]
    return pos[b_idx] if bool((pos >= 0).all()) else None
