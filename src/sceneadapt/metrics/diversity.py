"""Diversity: mean distance of random embedding pairs (docs/facts.md §5.2)."""

from __future__ import annotations

import torch
from torchmetrics import Metric

from sceneadapt.errors import InputError
from sceneadapt.metrics._state import cat_state, state_dim
from sceneadapt.metrics.functional import check_embeddings, diversity


class Diversity(Metric):
    """Mean L2 over ``pairs`` (300) seeded random pairs of the accumulated embeddings.

    ``update(emb (N, D))``; ``compute()`` → float64 scalar; needs more than ``pairs`` samples.
    Pairs are drawn after a seeded order-independent hash order, so DDP and one process agree.
    """

    is_differentiable = False
    higher_is_better = None  # closer to the real data's diversity is better, not higher
    full_state_update = False

    def __init__(self, pairs: int = 300, seed: int = 0, **kwargs) -> None:
        super().__init__(**kwargs)
        if pairs < 1:
            raise InputError("Diversity", f"pairs must be ≥ 1, got {pairs}")
        self.pairs, self.seed = int(pairs), int(seed)
        self.add_state("emb", default=[], dist_reduce_fx="cat")

    def update(self, emb: torch.Tensor) -> None:
        """emb (N, D) float, finite."""
        check_embeddings("Diversity.update", "emb", emb, dim=state_dim(self.emb))
        self.emb.append(emb.detach().float())

    def compute(self) -> torch.Tensor:
        emb = cat_state(self.emb)
        if emb is None:
            raise InputError("Diversity", f"needs more than pairs={self.pairs} embeddings, got 0")
        return torch.tensor(diversity(emb, self.pairs, self.seed), dtype=torch.float64)
