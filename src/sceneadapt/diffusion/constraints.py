"""What a sampling run imposes on every x0 prediction: keyframe imputation (MDM's inbetweening baseline),
a keyframe warp (displacement map) and the start-pose anchor.

Each is a small object with ``check(shape)`` (an :class:`~sceneadapt.errors.InputError` naming it when its tensors
do not fit the sample ``(B, T, F)``) and ``apply(x0) -> x0``, which every loop of
:mod:`sceneadapt.diffusion.samplers` calls on its x̂0 per step (docs/sampling.md, "Keyframe motion warping",
"Start-pose anchoring").
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from sceneadapt.errors import InputError
from sceneadapt.motion.warp import anchor_start, keyframe_warp_channels, warp_to_keyframes


@dataclass
class Imputation:
    """Keyframes to impose on every x0 prediction (MDM's ``inpainted_motion`` / ``inpainting_mask``).

    Args:
        values: ``(B, T, F)`` ground-truth motion in the denoiser's (normalised) feature space.
        mask: ``(B, T)`` bool per frame (True = keyframe, all features imposed) or ``(B, T, F)``
            bool per feature (e.g. root only).
    """

    values: Tensor
    mask: Tensor

    def check(self, shape: tuple[int, ...]) -> None:
        where = "imputation"
        if tuple(self.values.shape) != tuple(shape):
            raise InputError(where, f"keyframe values must be {tuple(shape)}, got {tuple(self.values.shape)}")
        if self.mask.dtype != torch.bool or tuple(self.mask.shape) not in (tuple(shape[:2]), tuple(shape)):
            raise InputError(where, f"key mask must be bool {tuple(shape[:2])} or {tuple(shape)}, "
                                    f"got {self.mask.dtype} {tuple(self.mask.shape)}")
        if not bool(torch.isfinite(self.values[self._full_mask()]).all()):
            raise InputError(where, "keyframe values contain NaN or Inf at masked positions")

    def _full_mask(self) -> Tensor:
        return self.mask[..., None].expand_as(self.values) if self.mask.ndim == 2 else self.mask

    def apply(self, x0: Tensor) -> Tensor:
        """``where(mask, values, x0)``: keyframe entries replaced by the ground truth."""
        return torch.where(self._full_mask().to(x0.device), self.values.to(x0), x0)


@dataclass
class KeyframeWarp:
    """Keyframes every x0 prediction is warped through (displacement map; docs/sampling.md).

    Args:
        values: ``(B, T, F)`` target motion in the denoiser's (normalised) feature space.
        mask: ``(B, T)`` bool, True = keyframe (a sample with none is left as it is).
        kind: ``root`` (channels 0..3) or ``all`` (:data:`~sceneadapt.motion.warp.KEYFRAME_WARPS`).
    """

    values: Tensor
    mask: Tensor
    kind: str = "all"

    def check(self, shape: tuple[int, ...]) -> None:
        if keyframe_warp_channels(self.kind) is None:
            raise InputError("keyframe warp", f"kind must be root or all, got {self.kind!r}")
        Imputation(self.values, self.mask).check(shape)
        if self.mask.ndim != 2:
            raise InputError("keyframe warp", f"key mask must be per frame {tuple(shape[:2])}, got {tuple(self.mask.shape)}")

    def apply(self, x0: Tensor) -> Tensor:
        """x̂0 ``(B, T, F)`` warped through the keyframes on the kind's channels."""
        return warp_to_keyframes(x0, self.values, self.mask, keyframe_warp_channels(self.kind))


@dataclass
class StartAnchor:
    """Every x̂0 moved rigidly so that its first frame's root is at the canonical start pose
    (:func:`~sceneadapt.motion.warp.anchor_start`; docs/sampling.md "Start-pose anchoring"), then, if
    ``warp`` is given, warped through its keyframes with frame 0 held where the anchor put it (frame 0
    joins the keyframes at its own value, so a goal keyframe's offset fades in from zero at the start).

    Args:
        mean, std: ``(F,)`` the denoiser's feature normalisation (abs-root features).
        which: ``(B,)`` bool, the samples to anchor (None: all); a sample whose frame 0 is a keyframe
            is left to its keyframe.
        warp: the run's keyframe warp, or None.
    """

    mean: Tensor
    std: Tensor
    which: Tensor | None = None
    warp: KeyframeWarp | None = None

    def check(self, shape: tuple[int, ...]) -> None:
        if tuple(self.mean.shape) != (shape[-1],) or tuple(self.std.shape) != (shape[-1],):
            raise InputError("start anchor", f"mean and std must be ({shape[-1]},), got {tuple(self.mean.shape)}, "
                                             f"{tuple(self.std.shape)}")
        if self.which is not None and (self.which.dtype != torch.bool or tuple(self.which.shape) != (shape[0],)):
            raise InputError("start anchor", f"which must be bool ({shape[0]},), got {self.which.dtype} {tuple(self.which.shape)}")
        if self.warp is not None:
            self.warp.check(shape)

    def apply(self, x0: Tensor) -> Tensor:
        """x̂0 ``(B, T, F)`` anchored at its start (and warped through the keyframes, frame 0 held)."""
        x0 = anchor_start(x0, self.mean, self.std, self.which)
        if self.warp is None:
            return x0
        first = torch.zeros(self.warp.mask.shape, dtype=torch.bool, device=x0.device)
        first[:, 0] = True if self.which is None else self.which.to(x0.device)
        values = torch.where(first[..., None], x0, self.warp.values.to(x0))
        return warp_to_keyframes(x0, values, self.warp.mask.to(x0.device) | first, keyframe_warp_channels(self.warp.kind))
