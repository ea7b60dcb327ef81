"""FID over motion embeddings (docs/facts.md §5.2)."""

from __future__ import annotations

import torch
from torchmetrics import Metric

from sceneadapt.errors import InputError
from sceneadapt.metrics._state import cat_state, state_dim
from sceneadapt.metrics.functional import check_embeddings, fid


class FID(Metric):
    """Fréchet distance between Gaussians fitted to real and generated embeddings.

    ``update(emb (N, D), real=True|False)`` accumulates into the real or the generated set;
    ``compute()`` fits mean and unbiased covariance (``np.cov``) to each and returns the Fréchet
    distance (float64 scalar), with a symmetric eigen-decomposition square root
    (:func:`~sceneadapt.metrics.functional.frechet_distance`). Embeddings are kept as "cat"
    states, so under DDP the statistics are those of the union of all processes' samples.
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.add_state("real_emb", default=[], dist_reduce_fx="cat")
        self.add_state("fake_emb", default=[], dist_reduce_fx="cat")

    def update(self, emb: torch.Tensor, real: bool) -> None:
        """emb (N, D) float, finite; ``real`` selects the reference (True) or generated set."""
        if not isinstance(real, bool):
            raise InputError("FID.update", f"real must be True or False, got {real!r}")
        check_embeddings("FID.update", "emb", emb, dim=state_dim(self.real_emb, self.fake_emb))
        (self.real_emb if real else self.fake_emb).append(emb.detach().float())

    def compute(self) -> torch.Tensor:
        real, fake = cat_state(self.real_emb), cat_state(self.fake_emb)
        if real is None or fake is None:
            raise InputError("FID.compute", "needs both real (real=True) and generated (real=False) embeddings")
        return torch.tensor(fid(real, fake), dtype=torch.float64)
