"""The records a report metric is made of (the contract: :mod:`sceneadapt.eval.registry`), apart from the
registry itself so that a metric's own module can name them without importing the registry that imports it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import torch

from sceneadapt.datamodules.batch import lengths_to_pad_mask

Record = dict[str, np.ndarray]  # a row's per-sample arrays of one replication, by name


@dataclass(frozen=True)
class Clips:
    """One scored batch of one row, as a metric's ``per_sample`` hook receives it (shapes in the module docstring)."""

    table: str
    joints: torch.Tensor  # (B, T, 22, 3) m: world frame (scene tables) or canonical (inbetween)
    canonical: torch.Tensor  # (B, T, 22, 3) m: frame 0's root at the origin
    lengths: torch.Tensor  # (B,) int64
    fps: float
    reference: torch.Tensor | None = None  # (B, T, 22, 3) ground truth, canonical (inbetweening rows)
    key_mask: torch.Tensor | None = None  # (B, T) bool keyframes (inbetweening rows)

    @property
    def valid(self) -> torch.Tensor:
        """``(B, T)`` bool, True at each clip's first ``lengths[i]`` frames."""
        return ~lengths_to_pad_mask(self.lengths, self.joints.shape[1])


@dataclass
class RecordContext:
    """What a metric's ``value`` may read besides the record: the FID reference embeddings ``(N, E)`` (None: no
    FID), the replication's seed, the Diversity pair count, and a memo shared by one record's metrics."""

    reference_emb: np.ndarray | None = None
    seed: int = 0
    diversity_pairs: int = 300
    memo: dict[str, Any] = field(default_factory=dict)

    def once(self, name: str, compute: Callable[[], Any]) -> Any:
        """``compute()`` the first time ``name`` is asked for in this record, the same value after."""
        if name not in self.memo:
            self.memo[name] = compute()
        return self.memo[name]


@dataclass(frozen=True)
class MetricSpec:
    """A metric of the report (contract in the module docstring)."""

    key: str
    label: str
    value: Callable[[Record, RecordContext], float | None]
    needs: tuple[str, ...]
    tables: tuple[str, ...] = ()
    per_sample: Callable[[Clips], dict[str, np.ndarray]] | None = None
    digits: int = 3
    last: bool = False
