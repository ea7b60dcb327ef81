"""Reading torchmetrics "cat" states, which are a list before DDP sync and a tensor after it."""

from __future__ import annotations

import torch
from torchmetrics.utilities import dim_zero_cat


def cat_state(state: list[torch.Tensor] | torch.Tensor) -> torch.Tensor | None:
    """The concatenated rows of a "cat" state, or None when nothing was accumulated."""
    if isinstance(state, list) and not state:
        return None
    out = dim_zero_cat(state)
    return out if out.numel() else None


def state_dim(*states: list[torch.Tensor] | torch.Tensor) -> int | None:
    """Feature size of the first non-empty "cat" state of ``(N, D)`` rows, or None if all are empty."""
    for state in states:
        if isinstance(state, list):
            if state:
                return int(state[0].shape[1])
        elif state.numel():
            return int(state.shape[-1])
    return None
