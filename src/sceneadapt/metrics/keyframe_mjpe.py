"""Mean joint position error at keyframes and over all frames (docs/facts.md §3.3)."""

from __future__ import annotations

import torch
from torchmetrics import Metric

from sceneadapt.errors import InputError
from sceneadapt.metrics.functional import check_frame_mask, check_joints, keyframe_mjpe


class KeyframeMJPE(Metric):
    """MJPE in metres: ``{"key": error at keyframes, "all": error over all valid frames}``.

    ``update(pred_joints (B, T, 22, 3), gt_joints (B, T, 22, 3), key_mask (B, T) bool, mask=None)``
    where ``key_mask`` is True at keyframes and ``mask`` (B, T) bool is True at **valid** frames
    (i.e. ``~pad_mask``; None = all valid). The per-frame error is the mean over the 22 joints of
    the 3-D L2; each sequence's error is averaged over its keyframes ("key") or valid frames
    ("all"), then sequences are averaged (CondMDI's ``keyframe_error``). Sequences without a valid
    keyframe do not count towards "key". Sum states, exact under DDP.
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        for name in ("key_sum", "all_sum"):
            self.add_state(name, default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        for name in ("key_count", "all_count"):
            self.add_state(name, default=torch.tensor(0, dtype=torch.int64), dist_reduce_fx="sum")

    def update(self, pred_joints: torch.Tensor, gt_joints: torch.Tensor, key_mask: torch.Tensor,
               mask: torch.Tensor | None = None) -> None:
        where = "KeyframeMJPE.update"
        check_joints(where, "pred_joints", pred_joints)
        bt = tuple(pred_joints.shape[:2])
        check_joints(where, "gt_joints", gt_joints, batch_frames=bt)
        check_frame_mask(where, "key_mask", key_mask, bt)
        if mask is not None:
            check_frame_mask(where, "mask", mask, bt)
        key_err, has_key, all_err, has_frames = keyframe_mjpe(pred_joints, gt_joints, key_mask, mask)
        dev = self.key_sum.device
        self.key_sum += key_err[has_key].sum().to(dev)
        self.key_count += int(has_key.sum())
        self.all_sum += all_err[has_frames].sum().to(dev)
        self.all_count += int(has_frames.sum())

    def compute(self) -> dict[str, torch.Tensor]:
        if int(self.all_count) == 0:
            raise InputError("KeyframeMJPE", "no valid frames were given")
        key = self.key_sum / self.key_count if int(self.key_count) else torch.tensor(float("nan"), dtype=torch.float64)
        return {"key": key, "all": self.all_sum / self.all_count}
