"""MMP: how severe a violation is when it happens (paper "Evaluation Metrics")."""

from __future__ import annotations

import torch

from sceneadapt.metrics.scene.base import SceneCollisionMetric


class MeanMaxPenetration(SceneCollisionMetric):
    """Mean over colliding frames of the frame's deepest joint penetration ``max_v(−d_{t,v})``, metres.

    The depth is the full ``−d`` (not reduced by δ); δ only decides which frames collide.
    0 when no frame collides.
    """

    def compute(self) -> torch.Tensor:
        return self.sums().mmp().float()
