"""ZR / P50 / P90 penetration statistics (paper, table of penetration statistics)."""

from __future__ import annotations

from typing import Any

import torch
from torchmetrics.utilities import dim_zero_cat

from sceneadapt.metrics.scene.base import SceneCollisionMetric
from sceneadapt.metrics.scene.functional import DEFAULT_DELTA, FrameCollisions, depth_percentiles


class PenetrationStats(SceneCollisionMetric):
    """``compute() -> {"zr", "p50", "p90"}``: ZR = penetration-free frames among all valid frames, in
    percent (higher is better); P50/P90 = percentiles (linear interpolation) of the per-frame max
    penetration depth over colliding frames, metres (0 when none collide).

    Percentiles need every colliding frame's depth, so those are kept in a ``"cat"`` state (one
    float per colliding frame) and gathered across processes under DDP.
    """

    higher_is_better = None  # ZR up, P50/P90 down

    depths: list[torch.Tensor]

    def __init__(self, delta: float = DEFAULT_DELTA, **kwargs: Any) -> None:
        super().__init__(delta=delta, **kwargs)
        self.add_state("depths", [], dist_reduce_fx="cat")

    def _accumulate(self, fc: FrameCollisions) -> None:
        super()._accumulate(fc)
        self.depths.append(fc.max_depth[fc.colliding])

    def compute(self) -> dict[str, torch.Tensor]:
        depths = dim_zero_cat(self.depths) if len(self.depths) else torch.zeros(0, dtype=torch.float64, device=self.valid_frames.device)
        stats = {"zr": self.sums().zr(), **depth_percentiles(depths)}
        return {k: v.float() for k, v in stats.items()}
