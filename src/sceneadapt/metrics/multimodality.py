"""MultiModality: spread of repeated generations per caption (docs/facts.md §5.2)."""

from __future__ import annotations

import torch
from torchmetrics import Metric

from sceneadapt.errors import InputError
from sceneadapt.metrics._state import cat_state, state_dim
from sceneadapt.metrics.functional import check_embeddings, multimodality


class MultiModality(Metric):
    """Mean L2 between ``pairs`` (10) seeded random pairs of generations of each caption.

    ``update(emb (N, D), caption_ids (N,) int)``: row i is one generation for caption
    ``caption_ids[i]`` (the protocol uses 100 captions × 30 generations). ``compute()`` → float64
    scalar. Every caption needs ≥ ``pairs`` generations. DDP-consistent ("cat" states, hash order).
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    def __init__(self, pairs: int = 10, seed: int = 0, **kwargs) -> None:
        super().__init__(**kwargs)
        if pairs < 1:
            raise InputError("MultiModality", f"pairs must be ≥ 1, got {pairs}")
        self.pairs, self.seed = int(pairs), int(seed)
        self.add_state("emb", default=[], dist_reduce_fx="cat")
        self.add_state("caption_ids", default=[], dist_reduce_fx="cat")

    def update(self, emb: torch.Tensor, caption_ids: torch.Tensor) -> None:
        """emb (N, D) float, finite; caption_ids (N,) integer tensor."""
        check_embeddings("MultiModality.update", "emb", emb, dim=state_dim(self.emb))
        if (not isinstance(caption_ids, torch.Tensor) or caption_ids.is_floating_point()
                or caption_ids.is_complex() or caption_ids.dtype == torch.bool
                or tuple(caption_ids.shape) != (len(emb),)):
            got = (f"{caption_ids.dtype} {tuple(caption_ids.shape)}" if isinstance(caption_ids, torch.Tensor)
                   else type(caption_ids).__name__)
            raise InputError("MultiModality.update", f"caption_ids must be an integer tensor of shape "
                             f"({len(emb)},), got {got}")
        self.emb.append(emb.detach().float())
        self.caption_ids.append(caption_ids.detach().long())

    def compute(self) -> torch.Tensor:
        emb = cat_state(self.emb)
        if emb is None:
            raise InputError("MultiModality", "no embeddings were given")
        value = multimodality(emb, cat_state(self.caption_ids), self.pairs, self.seed)
        return torch.tensor(value, dtype=torch.float64)
