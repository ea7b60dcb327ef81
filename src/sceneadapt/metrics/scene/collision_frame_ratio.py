"""CFR: how often violations occur (paper "Evaluation Metrics")."""

from __future__ import annotations

import torch

from sceneadapt.metrics.scene.base import SceneCollisionMetric


class CollisionFrameRatio(SceneCollisionMetric):
    """Fraction of valid frames in which any joint has signed distance ``d < −δ`` (δ = 2 cm).

    Example: a wall filling x > 1 m (signed distance 1 − x on a 1 m grid) and a clip of two frames, the
    second with one joint 0.5 m inside it:

        >>> from sceneadapt.scene.sdf import SDFGrid
        >>> x = torch.arange(3.0)[:, None, None].expand(3, 3, 3)
        >>> wall = SDFGrid(values=1.0 - x, origin=torch.zeros(3, dtype=torch.float64),
        ...                spacing=torch.ones(3, dtype=torch.float64))
        >>> joints = torch.full((1, 2, 22, 3), 0.5)   # (B, T, 22, 3) world metres
        >>> joints[0, 1, 21, 0] = 1.5
        >>> cfr = CollisionFrameRatio()
        >>> cfr.update(joints, wall)
        >>> cfr.compute()
        tensor(0.5000)
    """

    def compute(self) -> torch.Tensor:
        return self.sums().cfr().float()
