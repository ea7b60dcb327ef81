"""GMD foot-skating ratio (docs/facts.md §6)."""

from __future__ import annotations

import torch

from sceneadapt.errors import InputError
from sceneadapt.metrics._state import SequenceMean
from sceneadapt.metrics.functional import check_frame_mask, check_joints, foot_skating


class FootSkating(SequenceMean):
    """Mean over sequences of the fraction of frame transitions where a foot skates (GMD).

    ``update(joints (B, T, 22, 3), mask=None)``: global joint positions in metres, Y up, at ``fps``;
    ``mask`` (B, T) bool is True at **valid** frames (a prefix per sequence; None = all valid).
    Feet are joints 10/11; a foot skates on t → t+1 when it is below 5 cm in both frames and its xz
    speed and the 5-frame ``uniform_filter1d`` average of that speed both exceed 0.5 m/s (see
    :func:`~sceneadapt.metrics.functional.foot_skating`). The ratio is over a sequence's L − 1 valid
    transitions, or over T − 1 with ``padded_denominator=True`` (the reference's padded length:
    196 frames → 195). Sum states, exact under DDP.
    """

    def __init__(self, fps: float = 20.0, height_thresh: float = 0.05, speed_thresh: float = 0.5,
                 window: int = 5, padded_denominator: bool = False, **kwargs) -> None:
        super().__init__(**kwargs)
        if fps <= 0 or window < 1:
            raise InputError("FootSkating", f"fps must be > 0 and window ≥ 1, got fps={fps}, window={window}")
        self.fps, self.height_thresh, self.speed_thresh = float(fps), float(height_thresh), float(speed_thresh)
        self.window, self.padded_denominator = int(window), bool(padded_denominator)

    def update(self, joints: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        check_joints("FootSkating.update", "joints", joints)
        if mask is not None:
            check_frame_mask("FootSkating.update", "mask", mask, tuple(joints.shape[:2]))
        ratios = foot_skating(joints, mask, fps=self.fps, height_thresh=self.height_thresh,
                              speed_thresh=self.speed_thresh, window=self.window,
                              padded_denominator=self.padded_denominator)
        self._add(ratios)
