"""The null text of classifier-free guidance, as every backbone applies it (MDM's ``mask_cond``)."""

from __future__ import annotations

import torch
from torch import Tensor


def null_text(text_emb: Tensor, uncond: bool | Tensor, *, training: bool, drop_prob: float) -> Tensor:
    """``text_emb (B, D)`` with the null text (zeros) where ``uncond`` (True, or a ``(B,)`` bool tensor)
    is set and, in training, for a ``drop_prob`` share of the samples drawn with ``torch.rand``
    (classifier-free training: the same network learns the unconditional term)."""
    B = text_emb.shape[0]
    if isinstance(uncond, Tensor):
        drop = uncond.to(device=text_emb.device, dtype=torch.bool).reshape(B)
    elif uncond:
        return torch.zeros_like(text_emb)
    else:
        drop = torch.zeros(B, dtype=torch.bool, device=text_emb.device)
    if training and drop_prob > 0:
        drop = drop | (torch.rand(B, device=text_emb.device) < drop_prob)
    return torch.where(drop[:, None], torch.zeros_like(text_emb), text_emb)
