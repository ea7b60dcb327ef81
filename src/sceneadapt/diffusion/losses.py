"""Training losses on the x0 prediction: MDM's masked L2 plus the paper's geometric losses.

Supplementary §8.A ("MDM Pretraining") trains with::

    L = L_t2m + λ_joints L_joints + λ_vel L_vel,          λ_joints = 1, λ_vel = 100
    L_t2m    = ‖x0 − x̂0‖²                                   (MDM's masked_l2, docs/facts.md §2.1)
    L_joints = ‖FK(x0) − FK(x̂0)‖²
    L_vel    = ‖diff(FK(x0)) − diff(FK(x̂0))‖²              (diff = temporal difference of joints)

Every term is a mean over the valid (unpadded) entries: ``Σ mask·(a − b)² / (Σ mask · width)``, the
normalisation of MDM's ``masked_l2`` (width 263 for features, 22·3 for joints). ``FK`` is
``sceneadapt.motion.joints_from_features`` on DE-normalised features (``x·std + mean``); it is
differentiable, so the geometric terms train the denoiser through it. A velocity is valid where both
of its frames are.

A batch whose clips were grouped by length (``datamodules/bucketing.py``) carries ``loss_frames``, the
frames it stands for; a stage scales its training loss by :func:`frame_weight` so each frame weighs the
same whatever batch it lands in, as in randomly drawn batches (a frame mean per batch would weigh the
frames of a batch of short clips 2–3× those of a batch of long clips). Logged terms stay frame means.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from sceneadapt.errors import InputError

JointsFn = Callable[..., Tensor]
"""``joints_fn(features (..., T, 263), abs_root: bool) -> joints (..., T, 22, 3)``."""


def masked_l2(a: Tensor, b: Tensor, valid: Tensor) -> Tensor:
    """``Σ valid·(a − b)² / (Σ valid · width)`` for ``a, b (B, T, ...)``, ``valid (B, T)`` bool."""
    sq = (a - b).square().flatten(2)  # (B, T, width)
    w = valid.to(sq.dtype)
    return (sq.sum(-1) * w).sum() / (w.sum() * sq.shape[-1]).clamp(min=1)


def _default_joints_fn() -> JointsFn:
    from sceneadapt.motion import joints_from_features  # the one home of features -> joints

    return joints_from_features


def x0_losses(
    x0: Tensor,
    x0_hat: Tensor,
    pad_mask: Tensor | None,
    *,
    mean: Tensor | None = None,
    std: Tensor | None = None,
    abs_root: bool = True,
    lambda_joints: float = 1.0,
    lambda_vel: float = 100.0,
    joints_fn: JointsFn | None = None,
) -> dict[str, Tensor]:
    """The Stage 0 (and Stage 1/2) training loss.

    Args:
        x0, x0_hat: ``(B, T, 263)`` normalised target and prediction.
        pad_mask: ``(B, T)`` bool, True = padded (excluded); ``None``: all frames count.
        mean, std: ``(263,)`` normalisation statistics; needed when a geometric λ is non-zero.
        abs_root: features carry the global root (the paper's representation, CondMDI's abs_3d).
        lambda_joints, lambda_vel: weights of L_joints and L_vel (paper: 1 and 100; 0 skips FK).
        joints_fn: features -> joints (default ``sceneadapt.motion.joints_from_features``).

    Returns:
        ``{"loss", "l2", "joints", "vel"}`` scalars; ``loss`` is the weighted sum.
    """
    if x0.shape != x0_hat.shape or x0.ndim != 3:
        raise InputError("loss", f"x0 and x0_hat must both be (B, T, F), got {tuple(x0.shape)} and {tuple(x0_hat.shape)}")
    B, T = x0.shape[:2]
    if pad_mask is None:
        valid = torch.ones(B, T, dtype=torch.bool, device=x0.device)
    elif pad_mask.shape != (B, T) or pad_mask.dtype != torch.bool:
        raise InputError("loss", f"pad_mask must be bool ({B}, {T}), got {pad_mask.dtype} {tuple(pad_mask.shape)}")
    else:
        valid = ~pad_mask
    out = {"l2": masked_l2(x0, x0_hat, valid)}
    zero = x0_hat.new_zeros(())
    if lambda_joints or lambda_vel:
        if mean is None or std is None:
            raise InputError("loss", "geometric losses need the normalisation mean and std")
        fk = joints_fn or _default_joints_fn()
        j = fk(x0 * std + mean, abs_root=abs_root)  # (B, T, 22, 3)
        j_hat = fk(x0_hat * std + mean, abs_root=abs_root)
        out["joints"] = masked_l2(j, j_hat, valid) if lambda_joints else zero
        vel_valid = valid[:, 1:] & valid[:, :-1]
        out["vel"] = masked_l2(j[:, 1:] - j[:, :-1], j_hat[:, 1:] - j_hat[:, :-1], vel_valid) if lambda_vel else zero
    else:
        out["joints"] = out["vel"] = zero
    out["loss"] = out["l2"] + lambda_joints * out["joints"] + lambda_vel * out["vel"]
    return out


def frame_weight(valid: Tensor, loss_frames: Tensor | float) -> Tensor:
    """``Σ valid / loss_frames``: the weight of a length-bucketed batch's frame-mean loss.

    >>> frame_weight(torch.tensor([[True, True, False], [True, False, False]]), 6.0)
    tensor(0.5000)
    """
    return valid.sum().to(torch.float32) / torch.as_tensor(loss_frames, dtype=torch.float32, device=valid.device)
