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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sceneadapt.adapters.base import Adapter, AdapterConfig, AdapterContext, TokenLayout
from sceneadapt.backbones.spec import BackboneSpec
from sceneadapt.errors import InputError


@dataclass(frozen=True)
class SceneCoConfig(AdapterConfig):
    """``scene_tokens``: ``"patch"`` (P patch tokens, the paper) or ``"class"`` (the ViT class token
    only, Table 5); ``scene_dim``: d_s; ``num_patches``: P (64 for a 24³ grid and patch 6), both None
    until the stage that owns the scene encoder sets them from it (Stage 2 does);
    ``heads``: attention heads; ``null_init_std``: scale of the null-scene initialisation;
    ``mask_text_token``: the prefix (text) token receives nothing from the scene (the paper's text
    mask; False is the "w/o text mask" ablation of Fig. "Effect of Prior Preserving Designs")."""

    scene_tokens: Literal["patch", "class"] = "patch"
    scene_dim: int | None = None
    num_patches: int | None = None
    heads: int = 4
    attn_dim: int | None = None
    null_init_std: float = 0.02
    mask_text_token: bool = True

    def __post_init__(self) -> None:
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
        return self.w_k(s).view(B, -1, nh, hd), self.w_v(s).view(B, -1, nh, hd)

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
        q_in = self.norm_q(motion)
        key = f"sceneco{self.block_index}_{B}_{h.dtype}"
        if ctx.static_active and nh * self.config.num_tokens <= self.attn_dim:  # folded form: fewer FLOPs
            m, c, n = ctx.static(key, self._static_sources(ctx), lambda: self._folded(ctx, B, h.dtype))
            m, c, n = m.to(q_in.dtype), c.to(q_in.dtype), n.to(q_in.dtype)
            if m.shape[0] == 1:  # shared null-scene factors: one GEMM over all B·T rows
                scores = torch.addmm(c[0], q_in.reshape(-1, q_in.shape[-1]), m[0]).view(B, -1, m.shape[-1])
            else:
                scores = torch.baddbmm(c, q_in, m)  # (B, T, H·P)
            weights = scores.unflatten(-1, (nh, -1)).softmax(-1).flatten(-2)
            if n.shape[0] == 1:
                new = torch.addmm(motion.reshape(-1, motion.shape[-1]), weights.reshape(-1, weights.shape[-1]), n[0])
                new = new.view(motion.shape)
            else:
                new = torch.baddbmm(motion, weights, n)
        else:
            k, v = ctx.static(key, self._static_sources(ctx), lambda: self._keys_values(ctx, B, h.dtype))
            q = self.w_q(q_in).view(B, -1, nh, hd).transpose(1, 2)
            att = F.scaled_dot_product_attention(q, k.transpose(1, 2), v.transpose(1, 2))
            new = motion + self.w_o(att.transpose(1, 2).reshape(B, -1, self.attn_dim))
        if ctx.pad_mask is not None:  # padded frames keep their value bit for bit
            pad = ctx.pad_mask
            if P != layout.prefix_tokens:  # ablation: the prefix tokens are queries too, never padded
                pad = torch.cat([pad.new_zeros(B, layout.prefix_tokens), pad], dim=1)
            new = torch.where(pad[..., None], motion, new)
        return torch.cat([h[:, :P], new], dim=1)
