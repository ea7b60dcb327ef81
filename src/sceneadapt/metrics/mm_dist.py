"""Multimodal distance ("matching score", docs/facts.md §5.2)."""

from __future__ import annotations

import torch
from torchmetrics import Metric

from sceneadapt.errors import InputError
from sceneadapt.metrics.functional import check_embeddings


class MMDist(Metric):
    """Mean Euclidean distance between matched text and motion embeddings (trace / N).

    ``update(text_emb (N, D), motion_emb (N, D))``; ``compute()`` → float64 scalar. Sum states, so
    DDP is exact.
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.add_state("dist_sum", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0, dtype=torch.int64), dist_reduce_fx="sum")

    def update(self, text_emb: torch.Tensor, motion_emb: torch.Tensor) -> None:
        """text_emb, motion_emb (N, D) float, finite; row i of each is a matched pair."""
        check_embeddings("MMDist.update", "text_emb", text_emb)
        check_embeddings("MMDist.update", "motion_emb", motion_emb, dim=text_emb.shape[1])
        if len(text_emb) != len(motion_emb):
            raise InputError("MMDist.update", f"text_emb has {len(text_emb)} rows but motion_emb has "
                             f"{len(motion_emb)}")
        d = torch.linalg.vector_norm(text_emb.detach().double() - motion_emb.detach().double(), dim=1)
        self.dist_sum += d.sum().to(self.dist_sum.device)
        self.count += len(d)

    def compute(self) -> torch.Tensor:
        if int(self.count) == 0:
            raise InputError("MMDist", "no text–motion pairs were given")
        return self.dist_sum / self.count
