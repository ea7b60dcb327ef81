"""CFR: how often violations occur (paper "Evaluation Metrics")."""

from __future__ import annotations

import torch

from sceneadapt.metrics.scene.base import SceneCollisionMetric
from sceneadapt.metrics.scene.functional import safe_ratio


class CollisionFrameRatio(SceneCollisionMetric):
    """Fraction of valid frames in which any joint has signed distance ``d < −δ`` (δ = 2 cm).

    Example:
        >>> cfr = CollisionFrameRatio()
        >>> cfr.update(joints, sdf, mask=~batch["pad_mask"])   # joints (B, T, 22, 3)
        >>> cfr.compute()                                        # scalar float tensor in [0, 1]
    """

    def compute(self) -> torch.Tensor:
        return safe_ratio(self.colliding_frames, self.valid_frames)
