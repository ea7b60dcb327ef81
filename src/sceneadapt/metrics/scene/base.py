"""Shared states of the scene collision metrics (DDP-correct sums; paper "Evaluation Metrics")."""

from __future__ import annotations

from typing import Any

import torch
from torchmetrics import Metric

from sceneadapt.metrics.scene.functional import DEFAULT_DELTA, CollisionSums, FrameCollisions, SDFArg, frame_collisions


class SceneCollisionMetric(Metric):
    """Accumulates the sums CFR, MMP and JCR are made of; subclasses differ only in ``compute``.

    All three share identical states, so a ``MetricCollection`` of them (``compute_groups=True``, the
    default) queries the SDF once per update.

    ``update(joints, sdf, mask=None)``: joints ``(B, T, J, 3)`` world metres (J = 22), ``sdf`` one
    :class:`~sceneadapt.scene.sdf.SDFGrid` or a list of B, ``mask`` ``(B, T)`` bool, True = valid frame.
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    valid_frames: torch.Tensor
    colliding_frames: torch.Tensor
    depth_sum: torch.Tensor
    joint_fraction_sum: torch.Tensor

    def __init__(self, delta: float = DEFAULT_DELTA, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if not delta >= 0:
            raise ValueError(f"delta must be a non-negative distance in metres, got {delta}")
        self.delta = float(delta)
        self.add_state("valid_frames", torch.zeros((), dtype=torch.int64), dist_reduce_fx="sum")
        self.add_state("colliding_frames", torch.zeros((), dtype=torch.int64), dist_reduce_fx="sum")
        self.add_state("depth_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("joint_fraction_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")

    def _accumulate(self, fc: FrameCollisions) -> None:
        sums = CollisionSums.of(fc)
        self.valid_frames += sums.valid_frames
        self.colliding_frames += sums.colliding_frames
        self.depth_sum += sums.depth_sum
        self.joint_fraction_sum += sums.joint_fraction_sum

    def sums(self) -> CollisionSums:
        """The accumulated sums, whose ratios (:class:`CollisionSums`) the subclasses' ``compute`` return."""
        return CollisionSums(self.valid_frames, self.colliding_frames, self.depth_sum, self.joint_fraction_sum)

    def update(self, joints: torch.Tensor, sdf: SDFArg, mask: torch.Tensor | None = None) -> None:
        self._accumulate(frame_collisions(joints, sdf, mask, self.delta))
