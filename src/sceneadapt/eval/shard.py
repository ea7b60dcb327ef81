"""The work of an evaluation cut into shards that any process can run, and which process runs which.

A shard (:class:`WorkItem`) is one batch of one method row in one replication (``scene``, ``inbetween``,
``table4``), the real-motion rows of one replication (``real``), or the sampled probes (``probes``). The cut
depends on the recipe alone: a replication's entries (:meth:`~sceneadapt.eval.runner.Evaluation.replication_entries`)
are sorted by length and cut into ``sampling.batch_size`` batches whatever the number of processes, so every
batch computes the same arrays in any process, and each sample's noise (and an inbetweening row's keyframe
phase) is drawn from a seed of its own, :func:`entry_seeds` of (protocol seed, replication, entry): the same
for every row, as the protocol's common random numbers ask, and independent of the world size, of the batch
and of which process draws it.

:func:`assign` hands the shards to the ranks by their estimated cost (longest first, each to the least
loaded rank): the balance changes with the world size, the numbers do not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

KINDS = ("real", "scene", "inbetween", "table4", "probes")
# the streams of entry_seeds: sampling noise of the evaluation-set rows, of Table 4's clips, keyframe phases
NOISE, TABLE4, KEYFRAMES = 0, 1, 2


@dataclass(frozen=True)
class WorkItem:
    """One shard: ``kind`` (:data:`KINDS`), the row it belongs to (index into the kind's rows; -1: none),
    replication and batch; ``label`` names the row in progress lines; ``frames`` the frames it computes (batch
    size × padded length); ``cost`` its estimated relative cost (denoiser frame-evaluations: steps × guidance
    terms × frames), used to balance the ranks."""

    kind: str
    row: int
    rep: int
    batch: int
    label: str
    cost: float
    frames: float = 0.0

    @property
    def key(self) -> str:
        """Its record's file stem, unique in an evaluation: ``scene-row2-rep0-b3``, ``real-rep1``, ``probes``."""
        parts = [self.kind] + [f"{n}{v}" for n, v in (("row", self.row), ("rep", self.rep), ("b", self.batch)) if v >= 0]
        return "-".join(parts)


def entry_seeds(seed: int, rep: int, entries: Sequence[int], stream: int = NOISE) -> list[int]:
    """One 32-bit seed per entry from ``(seed, rep, entry, stream)`` (numpy's SeedSequence): which other
    entries share the batch, and which process samples it, do not enter.

    >>> entry_seeds(0, 1, [5, 9]) == [entry_seeds(0, 1, [5])[0], entry_seeds(0, 1, [9])[0]]
    True
    >>> entry_seeds(0, 1, [5]) != entry_seeds(0, 2, [5])
    True
    """
    return [int(np.random.SeedSequence([int(seed), int(rep), int(e), int(stream)]).generate_state(1)[0]) for e in entries]


def length_batches(ids: np.ndarray, lengths: np.ndarray, batch_size: int) -> list[np.ndarray]:
    """``ids`` sorted by length, longest first (short batches pad less; ties keep ``ids``' order), cut into
    chunks of ``batch_size``: the batches of a replication, whatever the world size.

    >>> [b.tolist() for b in length_batches(np.array([0, 1, 2]), np.array([10, 30, 20]), 2)]
    [[1, 2], [0]]
    """
    order = ids[np.argsort(-lengths[ids], kind="stable")]
    return [order[s:s + batch_size] for s in range(0, len(order), batch_size)]


def batch_frames(lengths: np.ndarray) -> float:
    """Frames a batch computes: its size × its longest clip (every clip is padded to it)."""
    return float(len(lengths) * int(np.max(lengths))) if len(lengths) else 0.0


def assign(items: Sequence[WorkItem], world_size: int) -> list[list[WorkItem]]:
    """The items of each rank: longest-processing-time first (each item, by decreasing cost, to the rank with
    the least cost so far; ties to the lower rank and the earlier item), then each rank's items in the given
    order (replication by replication, as one process runs them). Deterministic for given items.

    >>> its = [WorkItem("scene", 0, 0, b, "r", c) for b, c in enumerate([5.0, 1.0, 4.0, 2.0])]
    >>> [[i.batch for i in rank] for rank in assign(its, 2)]
    [[0, 1], [2, 3]]
    """
    if world_size < 1:
        raise ValueError(f"world_size must be >= 1, got {world_size}")
    loads, ranks = [0.0] * world_size, [[] for _ in range(world_size)]
    position = {id(it): k for k, it in enumerate(items)}
    for it in sorted(items, key=lambda i: (-i.cost, position[id(i)])):
        r = min(range(world_size), key=lambda k: (loads[k], k))
        ranks[r].append(it)
        loads[r] += it.cost
    return [sorted(rank, key=lambda i: position[id(i)]) for rank in ranks]


def makespan(items: Sequence[WorkItem], world_size: int, seconds_of=lambda it: it.cost) -> float:
    """The longest rank's total of ``seconds_of(item)`` under :func:`assign` (the sharded phase's wall time)."""
    return max((math.fsum(seconds_of(i) for i in rank) for rank in assign(items, world_size)), default=0.0)


class Progress:
    """Progress lines of one rank with the time left, per row and for the rank, from the seconds per cost unit
    measured so far on this rank for each kind of shard (a kind not run yet: the sampling kinds' rate), so the
    estimate sharpens as shards finish."""

    def __init__(self, items: Sequence[WorkItem], log, prefix: str = ""):
        self.log, self.prefix = log, prefix
        self.left = {it.key: it for it in items}
        self.cost: dict[str, float] = {}
        self.seconds: dict[str, float] = {}

    def _rate(self, kind: str) -> float | None:
        if self.cost.get(kind):
            return self.seconds[kind] / self.cost[kind]
        sampled = [k for k in ("scene", "inbetween", "table4", "probes") if self.cost.get(k)]
        return sum(self.seconds[k] for k in sampled) / sum(self.cost[k] for k in sampled) if sampled else None

    def _eta(self, items) -> str:
        rates = [(self._rate(i.kind), i.cost) for i in items]
        if any(r is None for r, _ in rates):
            return "time left: after the first sampled shard"
        return "~" + _duration(sum(r * c for r, c in rates))

    def finished(self, item: WorkItem, seconds: float) -> None:
        self.left.pop(item.key, None)
        self.cost[item.kind] = self.cost.get(item.kind, 0.0) + item.cost
        self.seconds[item.kind] = self.seconds.get(item.kind, 0.0) + seconds
        row_left = [i for i in self.left.values() if i.label == item.label]
        what = item.label + (f", replication {item.rep + 1}" if item.rep >= 0 else "") + \
            (f", batch {item.batch + 1}" if item.batch >= 0 else "")
        row = f"{len(row_left)} shard(s) of the row left here ({self._eta(row_left)})" if row_left else "row done here"
        rest = f"{self._eta(self.left.values())} left on this rank ({len(self.left)} shard(s))" if self.left else "this rank is done"
        self.log(f"{self.prefix}{what} done in {seconds:.1f} s; {row}; {rest}")


def _duration(seconds: float) -> str:
    """``42 s``, ``3.5 min``, ``2.1 h``, ``3.2 days``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    if seconds < 172800:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def guidance_terms(role: str) -> int:
    """Denoiser terms a row's sampling stacks per step, for balancing only: dual CFG (every scene row) 3, text
    CFG (Stage 0) 2, the inbetweening rows (null text, no guidance) 1."""
    from sceneadapt.eval.rows import Role

    if role == Role.STAGE0:
        return 2
    if role in (Role.IMPUTATION, Role.LORA, Role.CONDMDI, Role.CAKEY, Role.CAKEY_DENSE, Role.INBETWEEN_EXTRA, Role.STAGE1, Role.GT,
                Role.SCENE_GT):
        return 1
    return 3
