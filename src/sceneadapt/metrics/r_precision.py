"""R-precision top-1..k in batches of 32 (docs/facts.md §5.2)."""

from __future__ import annotations

import torch
from torchmetrics import Metric

from sceneadapt.errors import InputError
from sceneadapt.metrics._state import cat_state, state_dim
from sceneadapt.metrics.functional import check_embeddings, r_precision


class RPrecision(Metric):
    """Text→motion retrieval accuracy among ``batch_size`` candidates, top-1..``top_k``.

    ``update(text_emb (N, D), motion_emb (N, D))`` accumulates matched pairs ("cat" states);
    ``compute()`` returns a ``(top_k,)`` float64 tensor. Batches of exactly 32 with Euclidean
    distances, as the T2M protocol; a last partial batch is dropped and fewer than 32 pairs is an
    error. The batches are drawn from the accumulated set in a seeded, order-independent hash order
    (:func:`~sceneadapt.metrics.functional.canonical_order`), so the value depends only on the set
    of pairs and ``seed``: the same on one process and under DDP.
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    def __init__(self, top_k: int = 3, batch_size: int = 32, seed: int | None = 0, **kwargs) -> None:
        super().__init__(**kwargs)
        if not 1 <= top_k <= batch_size:
            raise InputError("RPrecision", f"top_k must be in 1..batch_size={batch_size}, got {top_k}")
        # seed=None batches in accumulation order: only meaningful on one process (DDP gathers rank-major)
        self.top_k, self.batch_size = int(top_k), int(batch_size)
        self.seed = None if seed is None else int(seed)
        self.add_state("text_emb", default=[], dist_reduce_fx="cat")
        self.add_state("motion_emb", default=[], dist_reduce_fx="cat")

    def update(self, text_emb: torch.Tensor, motion_emb: torch.Tensor) -> None:
        """text_emb, motion_emb (N, D) float, finite; row i of each is a matched pair."""
        dim = state_dim(self.text_emb)
        check_embeddings("RPrecision.update", "text_emb", text_emb, dim=dim)
        check_embeddings("RPrecision.update", "motion_emb", motion_emb, dim=text_emb.shape[1])
        if len(text_emb) != len(motion_emb):
            raise InputError("RPrecision.update", f"text_emb has {len(text_emb)} rows but motion_emb has "
                             f"{len(motion_emb)}")
        self.text_emb.append(text_emb.detach().float())
        self.motion_emb.append(motion_emb.detach().float())

    def compute(self) -> torch.Tensor:
        text, motion = cat_state(self.text_emb), cat_state(self.motion_emb)
        if text is None:
            raise InputError("RPrecision", f"needs at least {self.batch_size} text–motion pairs, got 0")
        top = r_precision(text, motion, top_k=self.top_k, batch_size=self.batch_size, seed=self.seed)
        return torch.from_numpy(top)
