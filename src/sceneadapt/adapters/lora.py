"""LoRA on the attention projections (the "MDM + LoRA" inbetweening baseline, paper Table 3).

``W' = W + (alpha / rank) * B @ A`` with ``A`` (rank, in) random and ``B`` (out, rank) zero, so the
adapter starts as the identity. Targets, per block, are module paths relative to the block
(``LoRAConfig.targets``; default: the spec's hook module, or the Linears inside it). Strict: a pattern matching no
``nn.Linear``/``nn.MultiheadAttention`` in a block raises, naming what the block holds.

How it attaches without editing the backbone (PEFT needs a special case here too):

- ``nn.Linear`` target: a forward hook adds ``scale * B(A(dropout(x)))`` to the output.
- ``nn.MultiheadAttention`` target: its fused ``in_proj_weight`` (q, k, v) is a bare parameter and
  its ``out_proj`` forward is never called (the functional attention reads ``out_proj.weight``), so
  an output hook cannot express LoRA. Instead a forward pre-hook substitutes the effective weights
  ``W + scale * B @ A`` for ``in_proj_weight`` and ``out_proj.weight`` for the duration of that one
  call (gradients flow to A and B), and an ``always_call`` forward hook puts the original
  ``Parameter`` objects back, so the backbone's parameters and state dict are never changed. Input
  dropout on the low-rank branch has no place in a merged weight, so ``dropout > 0`` is refused for
  these targets.
"""

from __future__ import annotations

import fnmatch
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.utils.hooks import RemovableHandle

from sceneadapt.adapters.base import AdapterConfig, WeightSwapAdapter
from sceneadapt.backbones.spec import BackboneSpec
from sceneadapt.errors import InputError


@dataclass(frozen=True)
class LoRAConfig(AdapterConfig):
    """``rank``, ``alpha`` (scale = alpha / rank), ``dropout`` (nn.Linear targets only) and
    ``targets``: fnmatch patterns relative to each block (empty: the spec's hook module when it is an
    ``nn.MultiheadAttention``/``nn.Linear``, else every ``nn.Linear`` inside it)."""

    rank: int = 8
    alpha: float = 8.0
    dropout: float = 0.0
    targets: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.rank <= 0 or not 0.0 <= self.dropout < 1.0:
            raise ValueError("LoRAConfig: rank must be positive and 0 <= dropout < 1")
        object.__setattr__(self, "targets", list(self.targets))  # a tuple from a recipe or JSON alike


class LowRank(nn.Module):
    """``delta W = scale * B @ A`` for a (out_features, in_features) weight."""

    def __init__(self, in_features: int, out_features: int, rank: int, scale: float, like: Tensor):
        super().__init__()
        self.scale = scale
        self.A = nn.Parameter(torch.empty(rank, in_features, dtype=like.dtype, device=like.device))
        self.B = nn.Parameter(torch.zeros(out_features, rank, dtype=like.dtype, device=like.device))
        nn.init.kaiming_uniform_(self.A, a=math.sqrt(5))  # as nn.Linear; B = 0 keeps W' = W at start

    def delta(self) -> Tensor:
        return self.scale * (self.B @ self.A)

    def forward(self, x: Tensor) -> Tensor:
        return self.scale * F.linear(F.linear(x, self.A), self.B)


class LoRAAdapter(WeightSwapAdapter):
    """LoRA for one block, the weight-swap form: it hooks its targets itself (``attach``), not the spec's hook point."""

    kind = "lora"

    def __init__(self, config: LoRAConfig, spec: BackboneSpec, block_index: int):
        super().__init__(config, spec, block_index)
        self.hook = spec.hook
        self.pairs = nn.ModuleDict()
        self.drop = nn.Dropout(config.dropout)

    def _targets(self, block: nn.Module, block_name: str) -> list[tuple[str, nn.Module]]:
        named = [(n, m) for n, m in block.named_modules() if n]
        hook_mod = dict(named).get(self.hook)
        # default: the hook module itself when it is an attention/Linear, else the Linears inside it
        default = [self.hook] if isinstance(hook_mod, (nn.Linear, nn.MultiheadAttention)) else [self.hook + ".*"]
        patterns = self.config.targets or default
        out: dict[str, nn.Module] = {}
        for pat in patterns:
            hit = [(n, m) for n, m in named if fnmatch.fnmatchcase(n, pat) and isinstance(m, (nn.Linear, nn.MultiheadAttention))]
            # a MultiheadAttention's out_proj is covered by the attention target itself
            hit = [(n, m) for n, m in hit if not any(n.startswith(o + ".") for o in out)]
            if not hit:
                kinds = ", ".join(f"{n} ({type(m).__name__})" for n, m in named)
                raise InputError("LoRAConfig.targets", f"{pat!r} matches no Linear/MultiheadAttention in {block_name}: {kinds}")
            out.update(hit)
        return list(out.items())

    def attach(self, block: nn.Module, block_name: str, enabled: Callable[[], bool]) -> list[RemovableHandle]:
        """Create the low-rank factors for this block's targets and hook them; returns the hooks."""
        cfg = self.config
        scale = cfg.alpha / cfg.rank
        hooks: list[RemovableHandle] = []
        for name, mod in self._targets(block, block_name):
            key = name.replace(".", "__")
            if isinstance(mod, nn.MultiheadAttention):
                if not mod._qkv_same_embed_dim or mod.in_proj_weight is None:
                    raise InputError("LoRAConfig.targets", f"{block_name}.{name}: separate q/k/v weights are not supported")
                if cfg.dropout > 0:
                    raise ValueError(f"LoRA dropout cannot apply to merged MultiheadAttention weights ({block_name}.{name})")
                d = mod.embed_dim
                self.pairs[key + "__in_proj"] = LowRank(d, 3 * d, cfg.rank, scale, mod.in_proj_weight)
                self.pairs[key + "__out_proj"] = LowRank(d, d, cfg.rank, scale, mod.out_proj.weight)
                hooks += self._hook_attention(mod, self.pairs[key + "__in_proj"], self.pairs[key + "__out_proj"], enabled)
            else:
                pair = LowRank(mod.in_features, mod.out_features, cfg.rank, scale, mod.weight)
                self.pairs[key] = pair

                def add_low_rank(m: nn.Module, args: Any, output: Tensor, pair: LowRank = pair) -> Tensor | None:
                    return output + pair(self.drop(args[0])) if enabled() else None

                hooks.append(mod.register_forward_hook(add_low_rank))
        return hooks

    @staticmethod
    def _hook_attention(mha: nn.MultiheadAttention, lr_in: LowRank, lr_out: LowRank, enabled: Callable[[], bool]) -> list[RemovableHandle]:
        saved: list[tuple[Tensor, Tensor] | None] = []

        def substitute(m: nn.Module, args: Any) -> None:
            if not enabled():
                saved.append(None)
                return
            w_in, w_out = mha._parameters["in_proj_weight"], mha.out_proj._parameters["weight"]
            saved.append((w_in, w_out))
            mha._parameters["in_proj_weight"] = w_in + lr_in.delta()
            mha.out_proj._parameters["weight"] = w_out + lr_out.delta()

        def restore(m: nn.Module, args: Any, output: Any) -> None:
            orig = saved.pop() if saved else None
            if orig is not None:
                mha._parameters["in_proj_weight"], mha.out_proj._parameters["weight"] = orig

        return [mha.register_forward_pre_hook(substitute), mha.register_forward_hook(restore, always_call=True)]
