"""SceneCo: scene conditioning by cross-attention (paper §"Stage 2", Supp. §8.C).

In every block, right after CaKey at the same hook point::

    h_out = h + M * Attn(LN(h) W_Q, LN(s) W_K, LN(s) W_V) W_O        # paper: ATT(h W_Q, s W_K, s W_V)

with ``s`` the voxel-ViT patch tokens (or its class token, Table 5 ablation), LayerNorm on the query
and on the key-value inputs (Supp. §8.C, "to stabilize adaptation"), ``W_O`` zero-initialised so the
layer starts as the identity, and ``M`` zero on the prefix/text token and on padded frames (those rows
are returned bit for bit unchanged). A learnable null-scene sequence replaces ``s`` when the scene is
absent (``scene=None``) or dropped for a sample (``has_scene`` False). Each layer owns its null
sequence: it lives in scene-token space (P, d_s) like ``s`` and is only ever seen through this layer's
``W_K, W_V``, so one per layer is the per-layer form of the paper's single ``∅_scene``.

Sampling (inside ``handle.static_cache()``, autograd off) reuses what depends on the scene alone:
the keys and values of ``s`` are the same at every denoising step, so they are computed once per
sampling run, and folded into the query and output projections (per head ``h``, scale ``1/√d_h``)::

    scores_h = LN(h) (W_Q,h^T K_h^T / √d_h) + b_Q,h K_h^T / √d_h      # (T, P): one (d, H·P) matrix
    out      = Σ_h softmax(scores_h) (V_h W_O,h^T) + b_O             # one (H·P, d) matrix

which is exact (the same sums, reordered) and turns the per-step work from two ``d × d`` projections
plus attention into two ``d × H·P`` products (H·P = 256 for 4 heads over 64 patches, d = 512).
``b_O`` rides in the second matrix as ``b_O / H`` on every row (each head's weights sum to one), so
the residual is the product's accumulator. When no row of the call has a scene (the null-scene
terms of dual CFG), every row shares the null scene's factors: they are computed and stored once,
and the products are two plain GEMMs over all rows. Training keeps the direct form above.

Query positions (``query_position="root"``; default ``"none"``, the paper's queries, which carry no
position): each motion frame ``i`` at root ``r_i = (x, z)`` (metres, canonical frame, read from x_t by
the stage: :attr:`AdapterContext.root_xz`) and each patch ``p`` at centre ``c_p`` get the same Fourier
code (:mod:`sceneadapt.scene.position`) through learned maps, one on the query input and one on the keys::

    q_i = (LN(h_i) + code(r_i) W_r + b_r) W_Q,     k_p = LN(s_p) W_K + code(c_p,xz) W_c + b_c

so ``q_i · k_p`` holds a learned function of ``code(r_i)`` and ``code(c_p)``, able to pick the patches
near the frame's own position. The key term depends on the patch alone, so the folded form above stays
exact: it rides in ``M``, and the query code enters ``LN(h) + code(r) W_r + b_r`` before the product.
``W_O`` is zero-initialised as before: identity at the start of Stage 2 with the option on.

Distance bias (``distance_bias`` β₀ > 0, with ``query_position="root"``; default 0, off): every score gets
``−β_h ‖r_i − c_p,xz‖²`` (metres², one learnable β_h = exp(log β_h) per head, started at β₀), so each
head starts by attending to the patches around the frame's own root, and learns how wide to look.
Measured without it, the learned codes leave attention diffuse (about 25 effective patches of 64, and
2.6× the uniform mass on the root's patch column in one layer only: benchmarks/RESULTS.md, "Does the
scene model read the room?"). The bias depends on x_t, so it is added at every step in either form, in
float32 (softmax over −β d² in bf16 would round away the differences between near patches).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sceneadapt.adapters.base import Adapter, AdapterConfig, AdapterContext, TokenLayout
from sceneadapt.backbones.spec import BackboneSpec
from sceneadapt.errors import InputError
from sceneadapt.scene.position import code_dim, fourier_code, patch_centres

QUERY_POSITIONS = ("none", "root")


@dataclass(frozen=True)
class SceneCoConfig(AdapterConfig):
    """``scene_tokens``: ``"patch"`` (P patch tokens, the paper) or ``"class"`` (the ViT class token
    only, Table 5); ``scene_dim``: d_s; ``num_patches``: P (64 for a 24³ grid and patch 6), both None
    until the stage that owns the scene encoder sets them from it (Stage 2 does);
    ``heads``: attention heads; ``null_init_std``: scale of the null-scene initialisation;
    ``mask_text_token``: the prefix (text) token receives nothing from the scene (the paper's text
    mask; False is the "w/o text mask" ablation of Fig. "Effect of Prior Preserving Designs");
    ``query_position``: ``"none"`` (the paper's queries, default) or ``"root"`` (a code of each frame's
    root (x, z) on the queries and of each patch centre on the keys; module docstring);
    ``patch_layout``: where the patches are, ``{"patches": [nx, ny, nz], "extent": [[xlo, xhi], [ylo,
    yhi], [zlo, zhi]]}`` (patches per axis over the canonical box in metres, token order x slowest), None
    until the stage that owns the scene encoder sets it (Stage 2 does; ``"root"`` needs it);
    ``distance_bias``: β₀ (m⁻²) of the scores' ``−β ‖r − c‖²`` term (module docstring; 0: none, the paper's;
    > 0 needs ``query_position="root"``)."""

    scene_tokens: Literal["patch", "class"] = "patch"
    scene_dim: int | None = None
    num_patches: int | None = None
    heads: int = 4
    attn_dim: int | None = None
    null_init_std: float = 0.02
    mask_text_token: bool = True
    query_position: Literal["none", "root"] = "none"
    patch_layout: dict | None = None
    distance_bias: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.distance_bias, (int, float)) and math.isfinite(self.distance_bias) and self.distance_bias >= 0):
            raise ValueError(f"SceneCoConfig.distance_bias must be a finite number >= 0, got {self.distance_bias!r}")
        if self.distance_bias and self.query_position != "root":
            raise ValueError("SceneCoConfig.distance_bias > 0 needs query_position='root' (the frames' positions)")
        if self.query_position not in QUERY_POSITIONS:
            raise ValueError(f"SceneCoConfig.query_position must be one of {QUERY_POSITIONS}, got {self.query_position!r}")
        if self.query_position == "root" and self.scene_tokens != "patch":
            raise ValueError("SceneCoConfig.query_position='root' needs scene_tokens='patch' (the class token has no place)")
        if self.scene_tokens not in ("patch", "class"):
            raise ValueError(f"SceneCoConfig.scene_tokens must be 'patch' or 'class', got {self.scene_tokens!r}")
        if any(v is not None and v <= 0 for v in (self.scene_dim, self.num_patches, self.attn_dim)) or self.heads <= 0:
            raise ValueError("SceneCoConfig: scene_dim, num_patches, heads and attn_dim must be positive")

    @property
    def num_tokens(self) -> int:
        if self.scene_tokens == "class":
            return 1
        if self.num_patches is None:
            raise ValueError("SceneCoConfig.num_patches is unset: give it, or the scene encoder's (Stage 2 sets it)")
        return self.num_patches

    def patch_centres_xz(self) -> Tensor:
        """``(P, 2)`` float64 canonical (x, z) of the patch centres in metres, from ``patch_layout``."""
        lay = self.patch_layout
        if lay is None:
            raise ValueError("SceneCoConfig.patch_layout is unset: give it, or the scene encoder's (Stage 2 sets it)")
        try:
            n = [int(v) for v in lay["patches"]]
            ext = [(float(lo), float(hi)) for lo, hi in lay["extent"]]
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"SceneCoConfig.patch_layout must be {{'patches': [nx, ny, nz], 'extent': 3 [lo, hi]}}, got {lay!r}") from None
        if len(n) != 3 or len(ext) != 3 or n[0] * n[1] * n[2] != self.num_tokens:
            raise ValueError(f"SceneCoConfig.patch_layout {lay!r} does not hold num_patches={self.num_patches} patches")
        return patch_centres(n, ext, 1)[:, [0, 2]]


class SceneCoAdapter(Adapter):
    """One SceneCo layer: ``(B, S, d) -> (B, S, d)``, identity at initialisation."""

    kind = "sceneco"

    def __init__(self, config: SceneCoConfig, spec: BackboneSpec, block_index: int):
        super().__init__(config, spec, block_index)
        d, ds = spec.width, config.scene_dim
        if ds is None:
            raise ValueError("SceneCoConfig.scene_dim is unset: give it, or the scene encoder's width (Stage 2 sets it)")
        da = config.attn_dim or d
        if da % config.heads:
            raise ValueError(f"SceneCoConfig.heads={config.heads} must divide the attention width {da}")
        self.heads, self.attn_dim = config.heads, da
        self.norm_q = nn.LayerNorm(d)
        self.norm_kv = nn.LayerNorm(ds)
        self.w_q = nn.Linear(d, da)
        self.w_k = nn.Linear(ds, da)
        self.w_v = nn.Linear(ds, da)
        self.w_o = nn.Linear(da, d)
        nn.init.zeros_(self.w_o.weight)  # zero-initialised output: h_out = h at the start of Stage 2
        nn.init.zeros_(self.w_o.bias)
        self.null_scene = nn.Parameter(torch.randn(config.num_tokens, ds) * config.null_init_std)
        self.q_pos: nn.Linear | None = None
        self.k_pos: nn.Linear | None = None
        if config.query_position == "root":  # code(r) W_r + b_r on the query input, code(c) W_c + b_c on the keys
            self.q_pos = nn.Linear(code_dim(2), d)
            self.k_pos = nn.Linear(code_dim(2), da)
            self.register_buffer("patch_code", fourier_code(config.patch_centres_xz()).float(), persistent=False)
        self.log_beta: nn.Parameter | None = None
        if config.distance_bias:  # one width per head, started at β₀ (module docstring)
            self.log_beta = nn.Parameter(torch.full((config.heads,), math.log(config.distance_bias)))
            self.register_buffer("patch_xz", config.patch_centres_xz().float(), persistent=False)

    def scene_tokens(self, ctx: AdapterContext, batch: int, dtype: torch.dtype) -> Tensor:
        """The (B, P, d_s) keys/values source: the context's tokens, the null scene where absent."""
        cfg = self.config
        null = self.null_scene.to(dtype)[None].expand(batch, -1, -1)
        s = ctx.scene
        if isinstance(s, tuple):  # (patch_tokens (B, P, d_s), class_token (B, d_s)) from VoxelViT
            s = s[0] if cfg.scene_tokens == "patch" else s[1][:, None]
        if s is None:
            return null
        if s.ndim != 3 or s.shape[1:] != (cfg.num_tokens, cfg.scene_dim):
            raise InputError(
                "scene", f"expected scene tokens (B, {cfg.num_tokens}, {cfg.scene_dim}) for scene_tokens={cfg.scene_tokens!r}, "
                f"got {tuple(s.shape)}"
            )
        s = s.to(dtype)
        if ctx.has_scene is not None:
            s = torch.where(ctx.has_scene[:, None, None], s, null)
        return s

    def _keys_values(self, ctx: AdapterContext, B: int, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        """``(B, P, H, d_h)`` keys and values of the scene tokens (or the null scene)."""
        s = self.norm_kv(self.scene_tokens(ctx, B, dtype))
        nh, hd = self.heads, self.attn_dim // self.heads
        k = self.w_k(s)
        if self.k_pos is not None:  # + code(c_p) W_c + b_c: (P, d_a), the same for every row
            k = k + self.k_pos(self.patch_code.to(k.dtype))
        return k.view(B, -1, nh, hd), self.w_v(s).view(B, -1, nh, hd)

    def _query_input(self, motion: Tensor, ctx: AdapterContext, prefix: int) -> Tensor:
        """``LN(h)`` of the query rows ``(B, S_q, d)``, plus ``code(r) W_r + b_r`` with ``query_position="root"``
        (``ctx.root_xz (B, T, 2)``; prefix rows, queries only in the text-mask ablation, have no place: code 0)."""
        q_in = self.norm_q(motion)
        if self.q_pos is None:
            return q_in
        r = ctx.root_xz
        B, T = motion.shape[0], motion.shape[1] - prefix
        if r is None or r.ndim != 3 or tuple(r.shape) != (B, T, 2) or not r.is_floating_point():
            got = "none" if r is None else f"{r.dtype} {tuple(r.shape)}"
            raise InputError("root_xz", f"SceneCo with query_position='root' needs the frames' root (x, z) in metres, "
                                        f"a float ({B}, {T}, 2) tensor in the context; got {got}")
        code = fourier_code(r.to(q_in.dtype))  # (B, T, C)
        if prefix:
            code = torch.cat([code.new_zeros(B, prefix, code.shape[-1]), code], dim=1)
        return q_in + self.q_pos(code)

    def _distance_bias(self, ctx: AdapterContext, prefix: int) -> Tensor | None:
        """``(B, S_q, H, P)`` float32 ``−β_h ‖r_i − c_p‖²`` (prefix query rows: 0), or None without the option.
        ``ctx.root_xz`` was checked by :meth:`_query_input`."""
        if self.log_beta is None:
            return None
        r = ctx.root_xz.float()  # (B, T, 2)
        d2 = (r[:, :, None, :] - self.patch_xz[None, None]).square().sum(-1)  # (B, T, P)
        bias = -self.log_beta.exp()[None, None, :, None] * d2[:, :, None, :]  # (B, T, H, P)
        if prefix:
            bias = torch.cat([bias.new_zeros(bias.shape[0], prefix, *bias.shape[2:]), bias], dim=1)
        return bias

    @staticmethod
    def _scores(q: Tensor, k: Tensor, bias: Tensor | None) -> Tensor:
        """``(B, H, S_q, P)`` float32 scores of queries ``q (B, H, S_q, d_h)`` against keys ``k (B, P, H, d_h)``,
        plus the distance bias ``(B, S_q, H, P)`` when given."""
        scores = (q @ k.permute(0, 2, 3, 1)).float() * q.shape[-1] ** -0.5
        return scores if bias is None else scores + bias.transpose(1, 2)

    def attention_weights(self, h: Tensor, ctx: AdapterContext, layout: TokenLayout) -> Tensor:
        """``(B, H, S_q, P)`` float32: the query rows' attention over the scene tokens for this layer's input
        ``h`` (the direct form; for diagnostics, e.g. ``benchmarks/bench_scene_reading.py``)."""
        P = layout.prefix_tokens if self.config.mask_text_token else 0
        prefix = layout.prefix_tokens - P
        q_in = self._query_input(h[:, P:], ctx, prefix)
        B, nh = h.shape[0], self.heads
        q = self.w_q(q_in).view(B, -1, nh, self.attn_dim // nh).transpose(1, 2)
        k, _ = self._keys_values(ctx, B, q.dtype)
        return self._scores(q, k, self._distance_bias(ctx, prefix)).softmax(-1)

    def _folded(self, ctx: AdapterContext, B: int, dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor]:
        """The scene-only factors of the module docstring: ``M (B', d, H·P)``, ``c (B', 1, H·P)``,
        ``N (B', H·P, d)`` with ``b_O / H`` added to every row of ``N``; ``B' = 1`` when every row of
        the call has the null scene (shared factors), else ``B' = B``."""
        no_scene = ctx.scene is None or (ctx.has_scene is not None and not bool(ctx.has_scene.any()))
        if no_scene:
            ctx = AdapterContext()  # the null scene alone, computed once for every row
            B = 1
        k, v = self._keys_values(ctx, B, dtype)
        nh, hd = self.heads, self.attn_dim // self.heads
        scale = hd**-0.5
        wq = self.w_q.weight.view(nh, hd, -1).to(k.dtype)  # (H, d_h, d)
        m = torch.einsum("hjd,bphj->bdhp", wq, k).flatten(2) * scale
        c = torch.einsum("hj,bphj->bhp", self.w_q.bias.view(nh, hd).to(k.dtype), k).reshape(B, 1, -1) * scale
        wo = self.w_o.weight.view(-1, nh, hd).to(v.dtype)  # (d, H, d_h)
        n = torch.einsum("bphj,ehj->bhpe", v, wo).flatten(1, 2) + self.w_o.bias.to(v.dtype) / nh
        return m, c, n

    def _static_sources(self, ctx: AdapterContext) -> tuple[Tensor | None, ...]:
        scene = ctx.scene if isinstance(ctx.scene, tuple) else (ctx.scene,)
        return (*scene, ctx.has_scene, *self.parameters())

    def forward(self, h: Tensor, ctx: AdapterContext, layout: TokenLayout) -> Tensor:
        B = h.shape[0]
        P = layout.prefix_tokens if self.config.mask_text_token else 0
        motion = h[:, P:]  # queries: motion frames only (the text token gets exactly nothing) unless ablated
        nh, hd = self.heads, self.attn_dim // self.heads
        q_in = self._query_input(motion, ctx, layout.prefix_tokens - P)
        bias = self._distance_bias(ctx, layout.prefix_tokens - P)
        key = f"sceneco{self.block_index}_{B}_{h.dtype}"
        if ctx.static_active and nh * self.config.num_tokens <= self.attn_dim:  # folded form: fewer FLOPs
            m, c, n = ctx.static(key, self._static_sources(ctx), lambda: self._folded(ctx, B, h.dtype))
            m, c, n = m.to(q_in.dtype), c.to(q_in.dtype), n.to(q_in.dtype)
            if m.shape[0] == 1:  # shared null-scene factors: one GEMM over all B·T rows
                scores = torch.addmm(c[0], q_in.reshape(-1, q_in.shape[-1]), m[0]).view(B, -1, m.shape[-1])
            else:
                scores = torch.baddbmm(c, q_in, m)  # (B, T, H·P)
            scores = scores.unflatten(-1, (nh, -1))
            if bias is not None:
                scores = scores.float() + bias
            weights = scores.softmax(-1).flatten(-2).to(n.dtype)
            if n.shape[0] == 1:
                new = torch.addmm(motion.reshape(-1, motion.shape[-1]), weights.reshape(-1, weights.shape[-1]), n[0])
                new = new.view(motion.shape)
            else:
                new = torch.baddbmm(motion, weights, n)
        else:
            k, v = ctx.static(key, self._static_sources(ctx), lambda: self._keys_values(ctx, B, h.dtype))
            q = self.w_q(q_in).view(B, -1, nh, hd).transpose(1, 2)
            if bias is None:
                att = F.scaled_dot_product_attention(q, k.transpose(1, 2), v.transpose(1, 2))
            else:  # the scores in float32 with the bias, as in the folded form
                att = self._scores(q, k, bias).softmax(-1).to(v.dtype) @ v.transpose(1, 2)
            new = motion + self.w_o(att.transpose(1, 2).reshape(B, -1, self.attn_dim))
        if ctx.pad_mask is not None:  # padded frames keep their value bit for bit
            pad = ctx.pad_mask
            if P != layout.prefix_tokens:  # ablation: the prefix tokens are queries too, never padded
                pad = torch.cat([pad.new_zeros(B, layout.prefix_tokens), pad], dim=1)
            new = torch.where(pad[..., None], motion, new)
        return torch.cat([h[:, :P], new], dim=1)
