"""How a paper claim is judged: a :class:`ClaimSpec` names the claim, the metric and threshold the report
shows, and its tests; each :class:`Test` compares one metric of named rows (``row.metric OP factor ·
other.metric``, or against a constant, or "falls along these rows"); :func:`evaluate_claim` gives the verdict.
The claims themselves are a table in :mod:`sceneadapt.eval.claims`. Verdicts:

- "reproduced": every test holds and the intervals of the spec's ``apart`` pairs do not overlap;
- "within noise": every test holds but one of those pairs overlaps (more replications would settle it);
- "not reproduced": a test fails; "not evaluated": a row or a metric is missing.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from typing import Any, Callable

OPS: dict[str, Callable[[float, float], bool]] = {"<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge}
LABELS = {"rp3": "R-P@3", "fid": "FID", "cfr": "CFR", "mmp": "MMP", "jcr": "JCR", "mjpe_all": "MJPE(all)",
          "mjpe_key": "MJPE(key)", "grid_coverage": "grid coverage", "foot_skating": "foot skating",
          "start_offset": "start offset (m)", "furniture_share": "furniture share", "start_offset_p90": "start offset p90 (m)",
          "seconds_per_sample": "s/sample"}


@dataclass(frozen=True)
class Test:
    """``rows[0].metric OP factor · rows[1].metric`` (two rows), ``rows[0].metric OP value`` (one row;
    ``"in"`` takes a ``(lo, hi)`` value), ``"falls"``: non-increasing along ``rows``, last < first, or
    ``"keeps"``: ``rows[0]`` is not below ``rows[1]``'s 95% interval (mean - ci); ``"keeps_below"``: not
    above it (mean + ci), for a metric where lower is better."""

    metric: str
    rows: tuple[str, ...]
    op: str
    value: Any = None
    factor: float = 1.0


@dataclass(frozen=True)
class ClaimSpec:
    claim: str
    metric: str
    threshold: str
    tests: tuple[Test, ...]
    apart: tuple[tuple[str, str, str], ...] = ()  # (metric, row, row): overlapping intervals = "within noise"
    needs: str = "Needs the rows it compares."  # the evidence when it cannot be evaluated
    note: Callable[[dict[str, dict]], str] | None = None  # more evidence (a diagnosis), from the rows
    skip_if_absent: bool = False  # a calibration check that is no claim without its rows: left out
    any_of: bool = False  # the claim holds when one of its tests does ("loses FID or R-P")


def row_mean(row: dict | None, key: str) -> float | None:
    """``row``'s mean of metric ``key`` over its replications (None: no row, no such metric, or no value)."""
    s = None if row is None else row["metrics"].get(key)
    return None if s is None or s.get("mean") is None else s["mean"]


def row_interval(row: dict, key: str) -> str:
    """``row``'s metric ``key`` as the report writes it: ``mean ± ci``."""
    s = row["metrics"][key]
    return f"{s['mean']:.3f} ± {s['ci']:.3f}"


def _overlap(a: dict, b: dict, key: str) -> bool:
    sa, sb = a["metrics"][key], b["metrics"][key]
    return abs(sa["mean"] - sb["mean"]) <= sa["ci"] + sb["ci"]


def _check(test: Test, rows: dict[str, dict]) -> tuple[bool, str] | None:
    """(holds, what was measured) or None when a row or a value is missing."""
    got = [rows.get(name) for name in test.rows]
    if any(r is None or row_mean(r, test.metric) is None for r in got):
        return None
    label, vals = LABELS.get(test.metric, test.metric), [row_mean(r, test.metric) for r in got]
    if test.op == "falls":
        ok = all(b <= a for a, b in zip(vals, vals[1:])) and vals[-1] < vals[0]
        return ok, f"{label} " + " → ".join(f"{v:.3f}" for v in vals)
    if test.op in ("keeps", "keeps_below"):
        below = test.op == "keeps_below"
        edge = vals[1] + (1 if below else -1) * got[1]["metrics"][test.metric]["ci"]
        return (vals[0] <= edge if below else vals[0] >= edge), (
            f"{label} {got[0]['name']} {row_interval(got[0], test.metric)} vs {got[1]['name']} {row_interval(got[1], test.metric)} "
            f"(its interval's {'top' if below else 'floor'} {edge:.3f})")
    if test.op == "in":
        lo, hi = test.value
        return lo <= vals[0] <= hi, f"{label} {got[0]['name']} {row_interval(got[0], test.metric)}"
    if len(got) == 1:
        return OPS[test.op](vals[0], test.value), f"{label} {got[0]['name']} {row_interval(got[0], test.metric)} (vs {test.value:g})"
    a, b = vals
    scaled = f"{test.factor:g} × " if test.factor != 1 else ""
    ratio = f", ratio {a / b:.2f}" if test.factor != 1 and b else ""
    return OPS[test.op](a, test.factor * b), (f"{label} {got[0]['name']} {row_interval(got[0], test.metric)} vs {scaled}"
                                              f"{got[1]['name']} {row_interval(got[1], test.metric)}{ratio}")


def evaluate_claim(spec: ClaimSpec, rows: dict[str, dict]) -> dict[str, str] | None:
    """The report's claims-table row for ``spec`` against ``rows`` (name -> row); None for a left-out check."""
    measured = [(t, _check(t, rows)) for t in spec.tests]
    if spec.any_of and any(c is not None for _, c in measured):  # one measured alternative is enough to judge
        measured = [(t, c) for t, c in measured if c is not None]
    checks = [c for _, c in measured]
    out = {"claim": spec.claim, "metric": spec.metric, "threshold": spec.threshold}
    if not checks or any(c is None for c in checks):  # no tests: the rows it ranges over are absent
        if spec.skip_if_absent:
            return None
        return {**out, "status": "not evaluated", "evidence": spec.needs}
    ok = (any if spec.any_of else all)(c[0] for c in checks)
    evidence = "; ".join(c[1] for c in checks) + (spec.note(rows) if spec.note else "") + "."

    def overlaps(metric: str, a: str, b: str) -> bool:
        return all(row_mean(rows.get(n), metric) is not None for n in (a, b)) and _overlap(rows[a], rows[b], metric)

    if spec.any_of:  # within noise when every alternative that holds is inside the intervals
        held = {t.metric for t, c in measured if c[0]}
        pairs = [p for p in spec.apart if p[0] in held]
        noise = bool(pairs) and all(overlaps(*p) for p in pairs)
    else:
        noise = any(overlaps(*p) for p in spec.apart)
    if not ok:
        status = "not reproduced"
    elif noise:
        status = "within noise"
        evidence += " The direction holds, but the 95% intervals overlap: more replications/samples would settle it."
    else:
        status = "reproduced"
    return {**out, "status": status, "evidence": evidence}
