"""Functional core of the scene metrics: per-joint signed distances and per-frame collisions.

Paper, Experiments "Evaluation Metrics": with ``d_{t,v}`` the signed distance of joint ``v`` at
frame ``t`` (negative inside), joint ``v`` collides iff ``d_{t,v} < −δ`` (δ = 2 cm). A frame collides
iff any joint does. A joint's penetration depth is ``−d_{t,v}`` (not reduced by δ); a frame's depth
is the maximum over its joints.

* CFR (collision-frame ratio): colliding frames / valid frames.
* MMP (mean max penetration, metres): mean of the per-frame max depth over colliding frames.
* JCR (joint-collision ratio): mean fraction of colliding joints, over colliding frames only.
* ZR: penetration-free frames in percent; P50/P90: percentiles of the per-frame max depth over
  colliding frames (paper, Table "penetration statistics").

Empty reductions (no valid frame, or no colliding frame) give 0 (ZR: 100 %): nothing penetrates.
The ratios are :class:`CollisionSums`' methods, the one home of each formula: the :mod:`sceneadapt.metrics.scene`
``Metric`` classes accumulate these sums, and the evaluation reduces its records' totals with them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence, Union

import torch

from sceneadapt.scene.sdf import COLLISION_DELTA, SDFGrid

DEFAULT_DELTA = COLLISION_DELTA  # metres, the paper's 2 cm tolerance (one home: sceneadapt.scene.sdf)

SDFArg = Union[SDFGrid, Sequence[SDFGrid]]


def joint_signed_distance(joints: torch.Tensor, sdf: SDFArg) -> torch.Tensor:
    """Signed distance of every joint, ``(B, T, J, 3)`` world metres -> ``(B, T, J)`` (joints' device).

    ``sdf`` is one :class:`SDFGrid` for the whole batch or a sequence of ``B`` (one per clip).
    """
    if joints.dim() != 4 or joints.shape[-1] != 3:
        raise ValueError(f"joints must have shape (B, T, J, 3), got {tuple(joints.shape)}")
    if isinstance(sdf, SDFGrid):
        return sdf.query(joints).to(joints.device)
    grids = list(sdf)
    if len(grids) != joints.shape[0] or not all(isinstance(g, SDFGrid) for g in grids):
        raise ValueError(f"sdf must be one SDFGrid or a sequence of B = {joints.shape[0]} SDFGrids, got {len(grids)} items")
    if all(g is grids[0] for g in grids):
        return grids[0].query(joints).to(joints.device)
    return torch.stack([g.query(j).to(joints.device) for g, j in zip(grids, joints)])


@dataclass
class FrameCollisions:
    """Per-frame collision facts, each ``(B, T)``.

    Attributes:
        valid: frames that count (the mask).
        colliding: valid frames with at least one joint at ``d < −δ``.
        max_depth: ``max_v(−d_{t,v})`` in metres (any sign; meaningful where ``colliding``).
        joint_fraction: fraction of the J joints with ``d < −δ``.
    """

    valid: torch.Tensor
    colliding: torch.Tensor
    max_depth: torch.Tensor
    joint_fraction: torch.Tensor


def frame_collisions(
    joints: torch.Tensor, sdf: SDFArg, mask: torch.Tensor | None = None, delta: float = DEFAULT_DELTA
) -> FrameCollisions:
    """Signed distances once, then every per-frame quantity the scene metrics need.

    Args:
        joints: ``(B, T, J, 3)`` in the scene's world frame (J = 22 for the paper's metrics).
        sdf: one :class:`SDFGrid` or a sequence of ``B``.
        mask: ``(B, T)`` bool, True = valid frame (the inverse of the batch's ``pad_mask``); default all.
        delta: tolerance δ in metres.
    """
    d = joint_signed_distance(joints, sdf)  # (B, T, J)
    b, t = joints.shape[:2]
    if mask is None:
        valid = torch.ones(b, t, dtype=torch.bool, device=joints.device)
    else:
        if mask.shape != (b, t):
            raise ValueError(f"mask must have shape (B, T) = {(b, t)}, got {tuple(mask.shape)}")
        if mask.dtype != torch.bool:
            raise ValueError(f"mask must be bool (True = valid frame), got {mask.dtype}")
        valid = mask.to(joints.device)
    hit = d < -delta  # (B, T, J)
    colliding = hit.any(dim=-1) & valid
    return FrameCollisions(
        valid=valid,
        colliding=colliding,
        max_depth=(-d).amax(dim=-1).to(torch.float64),
        joint_fraction=hit.to(torch.float64).mean(dim=-1),
    )


@dataclass
class CollisionSums:
    """The sums CFR, MMP, JCR and ZR are ratios of, each a tensor: scalars over a whole set of clips (the
    :mod:`sceneadapt.metrics.scene` ``Metric`` states, an evaluation record's totals) or ``(B,)`` per clip.
    Each ratio is computed here once, in float64; an empty denominator gives 0 (ZR 100 %).

    Attributes:
        valid_frames: frames that count.
        colliding_frames: valid frames with a joint at ``d < −δ``.
        depth_sum: Σ over colliding frames of the frame's max depth ``max_v(−d_{t,v})`` (m).
        joint_fraction_sum: Σ over colliding frames of the fraction of joints at ``d < −δ``.
    """

    valid_frames: torch.Tensor
    colliding_frames: torch.Tensor
    depth_sum: torch.Tensor
    joint_fraction_sum: torch.Tensor

    @classmethod
    def of(cls, fc: FrameCollisions, per_clip: bool = False) -> "CollisionSums":
        """The sums of one batch's :class:`FrameCollisions`: over every frame, or ``(B,)`` per clip."""
        dims = (1,) if per_clip else (0, 1)
        return cls(valid_frames=fc.valid.sum(dims), colliding_frames=fc.colliding.sum(dims),
                   depth_sum=torch.where(fc.colliding, fc.max_depth, 0.0).sum(dims),
                   joint_fraction_sum=torch.where(fc.colliding, fc.joint_fraction, 0.0).sum(dims))

    def cfr(self) -> torch.Tensor:
        """Collision-frame ratio: colliding frames / valid frames."""
        return safe_ratio(self.colliding_frames, self.valid_frames)

    def mmp(self) -> torch.Tensor:
        """Mean max penetration (m): mean of the per-frame max depth over colliding frames."""
        return safe_ratio(self.depth_sum, self.colliding_frames)

    def jcr(self) -> torch.Tensor:
        """Joint-collision ratio: mean fraction of colliding joints over colliding frames."""
        return safe_ratio(self.joint_fraction_sum, self.colliding_frames)

    def zr(self) -> torch.Tensor:
        """Penetration-free frames among the valid frames, in percent."""
        return 100.0 * (1.0 - self.cfr())


def safe_ratio(num: torch.Tensor | float, den: torch.Tensor | float) -> torch.Tensor:
    """``num / den`` in float64 (elementwise), 0 where ``den == 0`` (no frames: nothing penetrates)."""
    num, den = torch.as_tensor(num, dtype=torch.float64), torch.as_tensor(den, dtype=torch.float64)
    return torch.where(den > 0, num / torch.where(den > 0, den, 1.0), torch.zeros_like(num))


def collision_frame_ratio(joints: torch.Tensor, sdf: SDFArg, mask: torch.Tensor | None = None, delta: float = DEFAULT_DELTA) -> torch.Tensor:
    """CFR of one batch (scalar float32 tensor)."""
    return CollisionSums.of(frame_collisions(joints, sdf, mask, delta)).cfr().float()


def mean_max_penetration(joints: torch.Tensor, sdf: SDFArg, mask: torch.Tensor | None = None, delta: float = DEFAULT_DELTA) -> torch.Tensor:
    """MMP of one batch in metres (scalar float32 tensor)."""
    return CollisionSums.of(frame_collisions(joints, sdf, mask, delta)).mmp().float()


def joint_collision_ratio(joints: torch.Tensor, sdf: SDFArg, mask: torch.Tensor | None = None, delta: float = DEFAULT_DELTA) -> torch.Tensor:
    """JCR of one batch (scalar float32 tensor)."""
    return CollisionSums.of(frame_collisions(joints, sdf, mask, delta)).jcr().float()


def scene_metrics_per_clip(
    joints: torch.Tensor, sdf: SDFArg, mask: torch.Tensor | None = None, delta: float = DEFAULT_DELTA
) -> dict[str, torch.Tensor]:
    """CFR, MMP and JCR of each clip from one SDF pass: ``{"cfr", "mmp", "jcr"}``, each ``(B,)``
    float32 (per-clip reports, the ``generate`` CLI). Per-frame flags: :func:`frame_collisions`."""
    sums = CollisionSums.of(frame_collisions(joints, sdf, mask, delta), per_clip=True)
    return {"cfr": sums.cfr().float(), "mmp": sums.mmp().float(), "jcr": sums.jcr().float()}


def depth_percentiles(depths: torch.Tensor) -> dict[str, torch.Tensor]:
    """P50 and P90 (m, float64, linear interpolation) of the per-frame max depths of the colliding frames
    ``(N,)``; both 0 when no frame collides."""
    if depths.numel() == 0:
        zero = torch.zeros((), dtype=torch.float64, device=depths.device)
        return {"p50": zero, "p90": zero.clone()}
    q = torch.quantile(depths.to(torch.float64), torch.tensor([0.5, 0.9], dtype=torch.float64, device=depths.device))
    return {"p50": q[0], "p90": q[1]}
