"""The train loop's optimiser and learning-rate schedule, one config for every stage (``optim`` in a recipe)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable

import torch

from sceneadapt.config import Config
from sceneadapt.errors import InputError

LR_DECAYS = ("constant", "cosine")


@dataclass(frozen=True)
class OptimConfig(Config):
    """AdamW at ``lr`` with ``weight_decay`` (the paper: 1e-4, constant). ``warmup_steps`` ramps the rate
    up linearly; ``decay="cosine"`` takes it down to ``min_lr_ratio * lr`` at ``trainer.max_steps``
    (nanoGPT's 0.1): short CPU runs (the demo recipes) converge much further with both than at a
    constant rate (benchmarks/RESULTS.md, "Learning-rate schedule and the Stage 1 keyframe term")."""

    lr: float = 1e-4
    weight_decay: float = 0.0
    warmup_steps: int = 0
    decay: str = "constant"
    min_lr_ratio: float = 0.1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"OptimConfig.lr must be a finite number > 0, got {self.lr}")
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise ValueError(f"OptimConfig.weight_decay must be a finite number >= 0, got {self.weight_decay}")
        if self.warmup_steps < 0:
            raise ValueError(f"OptimConfig.warmup_steps must be >= 0, got {self.warmup_steps}")
        if self.decay not in LR_DECAYS:
            raise ValueError(f"OptimConfig.decay must be 'constant' or 'cosine', got {self.decay!r}")
        if not 0.0 <= self.min_lr_ratio <= 1.0:
            raise ValueError(f"OptimConfig.min_lr_ratio must be in [0, 1], got {self.min_lr_ratio}")

    def lr_factor(self, step: int, total: int) -> float:
        """The rate at ``step`` as a fraction of ``lr`` (``total``: the step a cosine decay ends at)."""
        f = min(1.0, (step + 1) / self.warmup_steps) if self.warmup_steps else 1.0
        if self.decay == "cosine":
            progress = min(1.0, step / total)
            f *= self.min_lr_ratio + (1.0 - self.min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))
        return f


def configure_optimizers(params: Iterable[torch.nn.Parameter], optim: OptimConfig, max_steps: int) -> Any:
    """AdamW over ``params`` and, unless the rate is constant, a per-step ``LambdaLR`` (Lightning's
    ``configure_optimizers`` form). ``max_steps`` <= 0 (no trainer limit) is refused for a cosine decay."""
    opt = torch.optim.AdamW(list(params), lr=optim.lr, weight_decay=optim.weight_decay)
    if optim.warmup_steps == 0 and optim.decay == "constant":
        return opt
    if optim.decay == "cosine" and max_steps <= 0:
        raise InputError("optim.decay", "'cosine' needs trainer.max_steps (the step the decay ends at)")
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda step: optim.lr_factor(step, max_steps))
    return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
