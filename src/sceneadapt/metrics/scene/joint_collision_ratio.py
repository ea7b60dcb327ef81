"""JCR: how widespread a violation is (paper "Evaluation Metrics")."""

from __future__ import annotations

import torch

from sceneadapt.metrics.scene.base import SceneCollisionMetric


class JointCollisionRatio(SceneCollisionMetric):
    """Mean fraction of the J joints with ``d < −δ``, computed only over colliding frames (pure
    extent, decoupled from CFR's frequency). 0 when no frame collides."""

    def compute(self) -> torch.Tensor:
        return self.sums().jcr().float()
