"""ControlNet on a motion transformer: the "MDM + ControlNet" baseline of the paper's Table 1.

ControlNet (Zhang et al. 2023; for MDM, OmniControl's ``cmdm``) runs a trainable copy of the frozen
transformer stack beside it, fed the control signal; every copy block's output goes through a
zero-initialised ``Linear(d, d)`` and is added to the output of the base block of the same depth::

    c_0     = x_0 + Z_in(hint(x_0, s))                   x_0: the base's input to block 0
    c_i     = copy_i(c_{i-1})                            copy_i: block i's weights at inject, trainable
    base_i  = block_i(base_{i-1}) + Z_i(c_i)             Z_in, Z_i zero-initialised

so it is the identity at initialisation (bit for bit: ``x + 0`` is ``x``). The control here is the scene:
the scene encoder's patch tokens ``s (B, P, d_s)``. They are *attended*, not pooled: each token of the
copy's input queries the patches (one cross-attention before the copy's first block, its output through
``Z_in``), so every frame's hint can depend on where the obstacles are, as ControlNet's per-frame spatial
hints do; a mean over the patches would keep one vector per room and lose where things are. Text and
time reach the copy through the base's own token 0 (the copy starts from the base's input).

Rows without a scene (``has_scene`` False, or ``scene=None``) get nothing from the copy, so the text-only
and unconditional terms of guidance are the frozen base exactly; padded frames are returned unchanged.

The layer is the weight-swap form (:class:`~sceneadapt.adapters.base.WeightSwapAdapter`): it hooks its
whole block, since what it adds is the block's output and what the copy needs is the block's call (its
input and its mask arguments), and it reads the call's scene from the context (``reads_context``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Callable, ClassVar

import torch
from torch import Tensor, nn
from torch.utils.hooks import RemovableHandle

from sceneadapt.adapters.base import AdapterConfig, AdapterContext, WeightSwapAdapter
from sceneadapt.backbones.spec import BackboneSpec
from sceneadapt.errors import InputError


@dataclass(frozen=True)
class ControlNetConfig(AdapterConfig):
    """``scene_dim``: d_s of the scene tokens and ``num_patches``: P, both None until the stage that owns
    the scene encoder sets them from it (Stage 2 does); ``heads``: heads of the hint's cross-attention."""

    scene_dim: int | None = None
    num_patches: int | None = None
    heads: int = 4

    def __post_init__(self) -> None:
        if any(v is not None and v <= 0 for v in (self.scene_dim, self.num_patches)) or self.heads <= 0:
            raise ValueError("ControlNetConfig: scene_dim, num_patches and heads must be positive")


def zero_linear(d_in: int, d_out: int) -> nn.Linear:
    """A ``Linear`` whose weight and bias are zero: ControlNet's zero convolution."""
    layer = nn.Linear(d_in, d_out)
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


def bare_copy(block: nn.Module) -> nn.Module:
    """A deep copy of ``block`` without any of its hooks (the adapter handle's and other kinds' live on the
    base block only), its parameters trainable; its mode is the base's until set."""
    memo: dict[int, Any] = {}
    for mod in block.modules():
        for name, value in vars(mod).items():
            if "hook" in name and isinstance(value, dict):
                memo[id(value)] = type(value)()
    twin = copy.deepcopy(block, memo)
    return twin.requires_grad_(True)


class SceneHint(nn.Module):
    """``(B, S, d)`` tokens, ``(B, P, d_s)`` scene tokens -> ``(B, S, d)`` hint, zero at initialisation:
    ``Z_in(Attn(LN(x), LN(s), LN(s)))``."""

    def __init__(self, d: int, scene_dim: int, heads: int):
        super().__init__()
        if d % heads:
            raise ValueError(f"ControlNetConfig.heads={heads} must divide the backbone width {d}")
        self.norm_q, self.norm_kv = nn.LayerNorm(d), nn.LayerNorm(scene_dim)
        self.attn = nn.MultiheadAttention(d, heads, kdim=scene_dim, vdim=scene_dim, batch_first=True)
        self.z_in = zero_linear(d, d)

    def forward(self, x: Tensor, scene: Tensor) -> Tensor:
        kv = self.norm_kv(scene.to(x.dtype))
        a, _ = self.attn(self.norm_q(x), kv, kv, need_weights=False)
        return self.z_in(a)


class ControlNetAdapter(WeightSwapAdapter):
    """One block of the ControlNet: the block's trainable copy (made at attach, from the base's weights then),
    its zero output projection ``Z_i`` and, in block 0, the scene hint."""

    kind = "controlnet"
    reads_context: ClassVar[bool] = True
    STREAM = "controlnet"  # the copy's running activation c_i, shared by the blocks within one backbone call

    def __init__(self, config: ControlNetConfig, spec: BackboneSpec, block_index: int):
        super().__init__(config, spec, block_index)
        if config.scene_dim is None or config.num_patches is None:
            raise ValueError("ControlNetConfig.scene_dim/num_patches are unset: give them, or the scene encoder's "
                             "(Stage 2 sets them)")
        self.seq_first = spec.layout == "seq_first"
        self.prefix_tokens = spec.prefix_tokens
        self.z_out = zero_linear(spec.width, spec.width)
        self.hint = SceneHint(spec.width, config.scene_dim, config.heads) if block_index == 0 else None
        self.block_copy: nn.Module | None = None

    def scene_rows(self, ctx: AdapterContext, batch: int) -> tuple[Tensor, Tensor] | None:
        """The patch tokens ``(B, P, d_s)`` and the ``(B,)`` rows that have a scene, or None when no row has."""
        s = ctx.scene[0] if isinstance(ctx.scene, tuple) else ctx.scene
        if s is None:
            return None
        cfg = self.config
        if s.ndim != 3 or tuple(s.shape[1:]) != (cfg.num_patches, cfg.scene_dim):
            raise InputError("scene", f"ControlNet expects patch tokens (B, {cfg.num_patches}, {cfg.scene_dim}), got {tuple(s.shape)}")
        has = ctx.has_scene if ctx.has_scene is not None else torch.ones(batch, dtype=torch.bool, device=s.device)
        return (s, has) if bool(has.any()) else None

    def _batch_first(self, x: Tensor) -> Tensor:
        return x.transpose(0, 1) if self.seq_first else x

    def _rows_to_change(self, has: Tensor, ctx: AdapterContext, shape: torch.Size) -> Tensor:
        """``(B, S, 1)`` bool: the tokens the control reaches (rows with a scene, frames not padded)."""
        B, S = shape[0], shape[1]
        keep = has[:, None].expand(B, S)
        if ctx.pad_mask is not None and ctx.pad_mask.shape[1] == S - self.prefix_tokens:
            pad = torch.cat([ctx.pad_mask.new_zeros(B, self.prefix_tokens), ctx.pad_mask], dim=1)
            keep = keep & ~pad
        return keep[..., None]

    def attach(self, block: nn.Module, block_name: str, enabled: Callable[[], bool],
               context: Callable[[], AdapterContext | None] = lambda: None) -> list[RemovableHandle]:
        """Copy ``block`` (its weights now: the base's) and hook it: its output gains ``Z_i(c_i)``."""
        self.block_copy = bare_copy(block).train(self.training)  # trains as the handle does, not as the frozen base

        def add_control(module: nn.Module, args: tuple, kwargs: dict, output: Any) -> Any:
            ctx = context()
            if not enabled() or ctx is None:
                return None
            out = output[0] if isinstance(output, tuple) else output
            h = self._batch_first(out)
            rows = self.scene_rows(ctx, h.shape[0])
            stream = ctx.cached(self.STREAM, dict)
            if self.hint is not None:
                if rows is None:
                    return None
                x0 = self._batch_first(args[0])
                stream["c"] = args[0] + self._batch_first(self.hint(x0, rows[0]))  # back in the block's layout
            if rows is None or "c" not in stream:
                return None
            c = self.block_copy(stream["c"], *args[1:], **kwargs)
            c = c[0] if isinstance(c, tuple) else c
            stream["c"] = c
            new = torch.where(self._rows_to_change(rows[1], ctx, h.shape), h + self.z_out(self._batch_first(c)), h)
            new = self._batch_first(new)
            return (new, *output[1:]) if isinstance(output, tuple) else new

        return [block.register_forward_hook(add_control, with_kwargs=True)]
