"""Marker-style skating ratio (MOJO/SAGA family, docs/facts.md §6) adapted to joints."""

from __future__ import annotations

import torch

from sceneadapt.errors import InputError
from sceneadapt.metrics._state import SequenceMean
from sceneadapt.metrics.functional import check_frame_mask, check_joints, skating_ratio


class SkatingRatio(SequenceMean):
    """Mean over sequences of the fraction of transitions where **both** feet slide near the floor.

    The reference variant uses heel markers (LHEE/RHEE) on a Z-up SMPL-X body; here they are
    replaced by joints 10/11 (L_foot/R_foot) with Y up — an adaptation, so numbers are comparable
    within this toolkit, not with published marker-based values. A transition t → t+1 skates when
    both feet move horizontally more than ``disp_thresh`` m/frame (defined at ``thresh_fps``,
    rescaled to the clip's ``fps`` so the speed is kept) and are below ``height_thresh`` (5 cm) in
    both frames. ``update(joints (B, T, 22, 3), mask=None)`` with ``mask`` True at valid frames.
    Sum states, exact under DDP.
    """

    def __init__(self, fps: float = 20.0, disp_thresh: float = 5e-3, thresh_fps: float = 20.0,
                 height_thresh: float = 0.05, **kwargs) -> None:
        super().__init__(**kwargs)
        if fps <= 0 or thresh_fps <= 0:
            raise InputError("SkatingRatio", f"fps and thresh_fps must be > 0, got {fps}, {thresh_fps}")
        self.fps, self.disp_thresh = float(fps), float(disp_thresh)
        self.thresh_fps, self.height_thresh = float(thresh_fps), float(height_thresh)

    def update(self, joints: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        check_joints("SkatingRatio.update", "joints", joints)
        if mask is not None:
            check_frame_mask("SkatingRatio.update", "mask", mask, tuple(joints.shape[:2]))
        ratios = skating_ratio(joints, mask, fps=self.fps, disp_thresh=self.disp_thresh,
                               thresh_fps=self.thresh_fps, height_thresh=self.height_thresh)
        self._add(ratios)
