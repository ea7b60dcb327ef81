"""Keyframe motion warping: a displacement map that takes a motion through its keyframes
(Witkin & Popović 1995, "Motion warping"; docs/sampling.md "Keyframe motion warping").

The offset ``target − x`` is measured at the keyframes, interpolated linearly in time between
consecutive keyframes, held constant before the first and after the last, and added to every frame:
the warped motion is exact at the keyframes and keeps the frame-to-frame shape of ``x`` in between
(the offset added changes slowly). With no keyframe in a sample the sample is left as it is.

The features are per-channel affine maps of the raw 263-d ones (normalisation), so a linear
displacement of normalised features is a linear displacement of raw ones: the warp can run on either.

:func:`anchor_start` is the other x̂0 constraint of the samplers: a rigid turn and shift of the whole
motion about Y that puts its first frame's root at the clip's canonical start (docs/sampling.md
"Start-pose anchoring").
"""

from __future__ import annotations

import torch
from torch import Tensor

from sceneadapt.errors import InputError
from sceneadapt.motion.skeleton import FEATURE_GROUPS

KEYFRAME_WARPS = ("none", "root", "all")
"""``none``: no warp (the paper's sampling); ``root``: the root channels (angle, global x/z, height in the
absolute-root form, :func:`~sceneadapt.motion.features.to_abs_root`); ``all``: every channel."""

ROOT_CHANNELS = slice(FEATURE_GROUPS["root_rot"].start, FEATURE_GROUPS["root_y"].stop)  # 0..3


def check_keyframe_warp(name: str, where: str = "keyframe_warp") -> str:
    """``name`` if it is one of :data:`KEYFRAME_WARPS`, else :class:`InputError` naming ``where``."""
    if name not in KEYFRAME_WARPS:
        raise InputError(where, f"must be one of {' | '.join(KEYFRAME_WARPS)}, got {name!r}")
    return name


def keyframe_warp_channels(name: str) -> slice | None:
    """The feature channels a warp named ``name`` moves (:data:`KEYFRAME_WARPS`): a slice, or None for ``none``."""
    check_keyframe_warp(name)
    return {"none": None, "root": ROOT_CHANNELS, "all": slice(None)}[name]


ANCHOR_CHANNELS = slice(FEATURE_GROUPS["root_rot"].start, FEATURE_GROUPS["root_vel"].stop)  # 0..2


def anchor_start(x: Tensor, mean: Tensor, std: Tensor, which: Tensor | None = None) -> Tensor:
    """``x`` turned and shifted about Y so that frame 0's root lies at the canonical start pose.

    In the absolute-root form (:func:`~sceneadapt.motion.features.to_abs_root`) channel 0 is the root
    half-angle ``a`` (the body faces its canonical direction turned by ``2a``) and channels 1-2 the root
    x, z; every other channel is in the root's own frame. A turn of the whole motion by ``-2 a_0`` about
    the frame-0 root, then a shift of that root to the origin, is therefore ``a -> a - a_0`` and
    ``p -> R(-2 a_0) (p - p_0)`` on those three channels alone: the same motion, rigidly moved, whose
    first frame is at (x, z) = (0, 0) facing +Z as a real clip's canonical frame 0 is (the paper's
    evaluation: the start pose "serves as the first frame's global position and rotation").

    Args:
        x: ``(B, T, 263)`` normalised abs-root features.
        mean, std: ``(263,)`` the normalisation (``raw = x * std + mean``).
        which: ``(B,)`` bool, the samples to anchor (None: all); the others are returned as they are.
    Returns:
        ``(B, T, 263)`` in ``x``'s dtype; only channels 0-2 change.
    """
    c = ANCHOR_CHANNELS
    m, s = mean[c].to(x), std[c].to(x)
    raw = x[..., c] * s + m  # (B, T, 3): half-angle, x, z
    a0, p0 = raw[:, :1, 0], raw[:, :1, 1:]
    turn = 2.0 * a0  # (B, 1)
    cos, sin = torch.cos(turn)[..., None], torch.sin(turn)[..., None]
    d = raw[..., 1:] - p0
    # inverse of the features' turn (x' = c x - s z, z' = s x + c z, features.joints_from_features)
    px = cos[..., 0] * d[..., 0] + sin[..., 0] * d[..., 1]
    pz = -sin[..., 0] * d[..., 0] + cos[..., 0] * d[..., 1]
    anchored = (torch.stack([raw[..., 0] - a0, px, pz], dim=-1) - m) / s
    if which is not None:
        anchored = torch.where(which.to(x.device)[:, None, None], anchored, x[..., c])
    out = x.clone()
    out[..., c] = anchored
    return out


def warp_to_keyframes(x: Tensor, targets: Tensor, key_mask: Tensor, channels: slice = slice(None)) -> Tensor:
    """``x`` displaced through ``targets`` at the keyframes on ``channels`` (module docstring).

    Args:
        x: ``(B, T, F)`` motion to warp.
        targets: ``(B, T, F)``; only the rows at ``key_mask`` are read.
        key_mask: ``(B, T)`` bool, True = keyframe; each sample has its own (none at all: unchanged).
        channels: the feature channels to warp (the others are returned as they are).
    Returns:
        ``(B, T, F)`` in ``x``'s dtype, equal to ``targets`` at keyframes on ``channels``.
    """
    B, T = x.shape[:2]
    if tuple(targets.shape) != tuple(x.shape) or tuple(key_mask.shape) != (B, T) or key_mask.dtype != torch.bool:
        raise InputError("keyframe warp", f"needs targets {tuple(x.shape)} and a bool key mask {(B, T)}, "
                                          f"got {tuple(targets.shape)} and {key_mask.dtype} {tuple(key_mask.shape)}")
    key_mask = key_mask.to(x.device)
    if not bool(key_mask.any()):
        return x
    xs, ts = x[..., channels], targets[..., channels].to(x)
    offset = torch.where(key_mask[..., None], ts - xs, torch.zeros_like(xs))  # (B, T, C), zero off keyframes
    frame = torch.arange(T, device=x.device).expand(B, T)
    # the nearest keyframe at or before / at or after each frame (-1 / T where there is none)
    prev = torch.where(key_mask, frame, torch.full_like(frame, -1)).cummax(1).values
    nxt = torch.where(key_mask, frame, torch.full_like(frame, T)).flip(1).cummin(1).values.flip(1)
    has = key_mask.any(1, keepdim=True)  # (B, 1)
    prev_i = torch.where(prev < 0, nxt, prev)  # before the first keyframe: hold the first
    nxt_i = torch.where(nxt >= T, prev_i, nxt)  # after the last: hold the last
    prev_i, nxt_i = (torch.where(has, i, torch.zeros_like(i)) for i in (prev_i, nxt_i))  # no keyframe: any index
    span = (nxt_i - prev_i).clamp_min(1)
    w = ((frame - prev_i).clamp_min(0) / span).clamp(0, 1).to(x.dtype)[..., None]  # 0 at prev, 1 at next
    C = offset.shape[-1]
    at = [offset.gather(1, i[..., None].expand(B, T, C)) for i in (prev_i, nxt_i)]
    d = torch.where(has[..., None], (1 - w) * at[0] + w * at[1], torch.zeros_like(xs))
    warped = torch.where(key_mask[..., None], ts, xs + d)  # exactly the targets at keyframes
    out = x.clone()
    out[..., channels] = warped
    return out
