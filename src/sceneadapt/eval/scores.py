"""One row's metrics over replications: the mean ± 95% interval of each metric's per-replication values (those
values are read off the rows' records by :mod:`sceneadapt.eval.registry`; the claims checked against the
summaries: :mod:`sceneadapt.eval.claims`).

Interval (docs/facts.md §5.2, the T2M protocol): ``1.96 · std / √reps`` with the population std
(``np.std``, ddof 0) of the per-replication values, as the reference scripts compute it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np


def load_record(path: str | Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def summarize(values: list[float]) -> dict[str, Any]:
    """``{"mean", "ci", "values"}``: mean ± 1.96·std/√reps over replications (std with ddof 0)."""
    v = np.asarray(values, dtype=np.float64)
    finite = v[np.isfinite(v)]
    if finite.size == 0:
        return {"mean": None, "ci": None, "values": [None] * len(v)}
    return {"mean": float(finite.mean()), "ci": float(1.96 * finite.std() / math.sqrt(finite.size)),
            "values": [float(x) if math.isfinite(x) else None for x in v]}


def aggregate(per_rep: list[dict[str, float]]) -> dict[str, dict[str, Any]]:
    keys = sorted({k for m in per_rep for k in m})
    return {k: summarize([m.get(k, float("nan")) for m in per_rep]) for k in keys}
