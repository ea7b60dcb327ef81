"""States shared by the metrics: reading torchmetrics "cat" states (a list before DDP sync, a tensor after it),
and the mean over sequences of a per-sequence value."""

from __future__ import annotations

import torch
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from sceneadapt.errors import InputError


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


class SequenceMean(Metric):
    """The mean over sequences of one value per sequence (a skating ratio): sum and count states, exact under
    DDP. Subclasses compute the values in ``update`` and hand them to :meth:`_add`."""

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.add_state("ratio_sum", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0, dtype=torch.int64), dist_reduce_fx="sum")

    def _add(self, values) -> None:
        """``values (B,)``: one per sequence of the batch."""
        self.ratio_sum += float(values.sum())
        self.count += len(values)

    def compute(self) -> torch.Tensor:
        if int(self.count) == 0:
            raise InputError(type(self).__name__, "no sequences were given")
        return self.ratio_sum / self.count
