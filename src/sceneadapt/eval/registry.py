"""The report's metrics, one registry: what each table column is, where its per-sample arrays come from and how
one replication's number is read off a row's record. Adding a metric to the report is one registration.

Contract of a metric (:class:`MetricSpec`, registered with :func:`register_metric` or the :func:`metric`
decorator):

- **Per-sample arrays** (optional ``per_sample`` hook). While a row of one of the spec's ``tables`` is scored,
  batch by batch, the hook receives a :class:`Clips`: joints ``(B, T, 22, 3)`` in metres, Y up, in the frame
  the table scores in (``scene_t2m``, ``scene_inbetween``: the world frame of the clip's room; ``inbetween``:
  the canonical frame), the canonical joints, ``lengths (B,)``, the valid-frame mask ``(B, T)``, the frame
  rate and, for inbetweening rows, the ground truth and the keyframe mask. It returns named arrays whose
  first axis is the clip, ``(B, ...)``; they are saved in the row's record (``samples/<row>_rep<r>.npz``),
  batches concatenated in order, so the number can be recomputed from disk. Which rows: every row of those
  tables that has motion (generated, real, ground truth), not the rows of embeddings alone.
- **One replication's value**: ``value(record, context) -> float | None`` from a row's record (per-sample
  arrays by name, every batch of one replication) and a :class:`RecordContext` (the FID reference, the
  replication's seed). It runs for every record holding all of ``needs``; ``None`` leaves the metric out
  of that row, NaN (nothing to measure) is written as ``null``.
- **Over replications**: ``mean ± 1.96·std/√n`` (std with ddof 0) over the replications with a finite value
  (:func:`~sceneadapt.eval.scores.summarize`), as every metric of the T2M protocol.
- **In the report**: ``results.json`` holds ``tables.<table>[i].metrics.<key> = {"mean", "ci", "values"}``
  and ``per_replication[r].<key>``; ``report.md``/``report.html`` show a column ``label`` in each of
  ``tables`` (``digits`` decimals), in registration order, the cost columns (``last``) at the end.

The paper's metrics are registered at the bottom of this module; their formulas live in
:mod:`sceneadapt.metrics` (one home each) and their per-sample arrays in :mod:`sceneadapt.eval.per_sample`.
A metric shipped with the package is its own module defining a :class:`MetricSpec` (the records it names are in
:mod:`sceneadapt.eval.metric_spec`, which that module imports instead of this one) and one registration line
here; any other code registers before the evaluation runs (docs/metrics.md).
"""

from __future__ import annotations

from typing import Callable, Iterator

import numpy as np
import torch

from sceneadapt.eval.metric_spec import Clips, MetricSpec, Record, RecordContext
from sceneadapt.metrics.functional import diversity, fid, mm_dist, r_precision
from sceneadapt.metrics.scene import CollisionSums
from sceneadapt.metrics.scene.functional import depth_percentiles, safe_ratio

__all__ = ["Clips", "MetricSpec", "RecordContext", "metric", "metric_specs", "per_sample_scores", "record_metrics",
           "register_metric", "table_columns", "unregister_metric"]

TABLES = ("scene_t2m", "inbetween", "scene_inbetween")
RP_BATCH = 32  # docs/facts.md §5.2: R-precision in batches of exactly 32

_SPECS: dict[str, MetricSpec] = {}


def register_metric(spec: MetricSpec) -> MetricSpec:
    """Add ``spec`` to the report; a key registered already, or an unknown table, raises ``ValueError``."""
    if spec.key in _SPECS:
        raise ValueError(f"metric {spec.key!r} is registered already")
    unknown = set(spec.tables) - set(TABLES)
    if unknown:
        raise ValueError(f"metric {spec.key!r} names unknown tables {sorted(unknown)} (tables: {', '.join(TABLES)})")
    _SPECS[spec.key] = spec
    return spec


def metric(key: str, label: str, needs: tuple[str, ...], tables: tuple[str, ...] = (),
           per_sample: Callable[[Clips], dict[str, np.ndarray]] | None = None, digits: int = 3, last: bool = False):
    """Decorator form of :func:`register_metric` on the ``value(record, context)`` function."""
    def register(value: Callable[[Record, RecordContext], float | None]):
        register_metric(MetricSpec(key, label, value, tuple(needs), tuple(tables), per_sample, digits, last))
        return value
    return register


def unregister_metric(key: str) -> None:
    _SPECS.pop(key, None)


def metric_specs() -> Iterator[MetricSpec]:
    return iter(list(_SPECS.values()))


def table_columns(table: str) -> tuple[tuple[str, str], ...]:
    """``(key, label)`` of the metrics ``table`` shows, in registration order, cost columns last."""
    shown = [s for s in _SPECS.values() if table in s.tables]
    return tuple((s.key, s.label) for s in sorted(shown, key=lambda s: s.last))


def digits(key: str) -> int:
    spec = _SPECS.get(key)
    return 3 if spec is None else spec.digits


def per_sample_scores(clips: Clips) -> dict[str, np.ndarray]:
    """Every registered hook's per-sample arrays for a batch of ``clips.table``."""
    out: dict[str, np.ndarray] = {}
    for spec in _SPECS.values():
        if spec.per_sample is not None and clips.table in spec.tables:
            out.update(spec.per_sample(clips))
    return out


def record_metrics(rec: Record, context: RecordContext) -> dict[str, float]:
    """One replication's value of every registered metric whose arrays ``rec`` holds."""
    out = {}
    for spec in _SPECS.values():
        if all(k in rec for k in spec.needs):
            value = spec.value(rec, context)
            if value is not None:
                out[spec.key] = float(value)
    return out


# --------------------------------------------------------------------------- the paper's metrics
_T1, _T3, _T4 = "scene_t2m", "inbetween", "scene_inbetween"
_EMB = ("motion_emb", "text_emb")
_COLLISION = ("valid_frames", "colliding_frames", "depth_sum", "joint_fraction_sum")


def _rp(rec: Record, ctx: RecordContext, k: int) -> float:
    """R-precision top-1..3 (batches of 32, Euclidean), once per record."""
    return float(ctx.once("rp", lambda: r_precision(rec["text_emb"], rec["motion_emb"], top_k=3, batch_size=RP_BATCH,
                                                   seed=ctx.seed))[k])


def _sums(rec: Record) -> CollisionSums:
    """A record's collision totals over its clips."""
    return CollisionSums(*(torch.tensor(float(rec[k].sum()), dtype=torch.float64) for k in _COLLISION))


def _share(rec: Record, num: str, den: str) -> float:
    return float(safe_ratio(float(rec[num].sum()), float(rec[den].sum())))


def _mean_with_key(rec: Record, key: str) -> float:
    """Mean over the clips with a valid keyframe (NaN when none has one)."""
    has = rec["has_key"].astype(bool)
    return float(rec[key][has].mean()) if has.any() else float("nan")


for _k, _label in (("rp1", "RP@1 ↑"), ("rp2", "RP@2 ↑"), ("rp3", "RP@3 ↑")):
    register_metric(MetricSpec(_k, _label, lambda rec, ctx, i=int(_k[-1]) - 1: _rp(rec, ctx, i), _EMB,
                               (_T1, _T3) if _k == "rp3" else (_T1,)))
register_metric(MetricSpec("fid", "FID ↓", lambda rec, ctx: fid(ctx.reference_emb, rec["motion_emb"])
                           if ctx.reference_emb is not None else float("nan"), _EMB, (_T1, _T3)))
register_metric(MetricSpec("mmdist", "MM-Dist ↓", lambda rec, ctx: mm_dist(rec["text_emb"], rec["motion_emb"]), _EMB, (_T1,)))
register_metric(MetricSpec("diversity", "Diversity →", lambda rec, ctx: diversity(
    rec["motion_emb"], min(ctx.diversity_pairs, len(rec["motion_emb"]) - 1), ctx.seed), _EMB, (_T1,)))
# CFR, MMP (m), JCR, ZR (%) from the clips' collision sums; P50/P90 (m) of the colliding frames' depths
register_metric(MetricSpec("cfr", "CFR ↓", lambda rec, ctx: _sums(rec).cfr(), _COLLISION, (_T1, _T4)))
register_metric(MetricSpec("mmp", "MMP (m) ↓", lambda rec, ctx: _sums(rec).mmp(), _COLLISION, (_T1, _T4)))
register_metric(MetricSpec("jcr", "JCR ↓", lambda rec, ctx: _sums(rec).jcr(), _COLLISION, (_T1, _T4)))
register_metric(MetricSpec("zr", "ZR (%) ↑", lambda rec, ctx: _sums(rec).zr(), _COLLISION, (_T1,), digits=1))
for _k, _label in (("p50", "P50 (m) ↓"), ("p90", "P90 (m) ↓")):
    register_metric(MetricSpec(_k, _label, lambda rec, ctx, k=_k: depth_percentiles(torch.from_numpy(
        np.asarray(rec["colliding_depth"], np.float64)))[k], _COLLISION + ("colliding_depth",), (_T1,)))
# keyframe error (m; also root-relative), foot skating and skating ratio: means over clips
register_metric(MetricSpec("mjpe_key", "MJPE key (m) ↓", lambda rec, ctx: _mean_with_key(rec, "mjpe_key"),
                           ("mjpe_key", "has_key"), (_T3, _T4)))
register_metric(MetricSpec("mjpe_key_local", "MJPE key, root-rel. (m) ↓",
                           lambda rec, ctx: _mean_with_key(rec, "mjpe_key_local"), ("mjpe_key_local", "has_key"), (_T3,)))
for _k, _label, _tables in (("mjpe_all", "MJPE all (m) ↓", (_T3, _T4)), ("mjpe_all_local", "MJPE all, root-rel. (m) ↓", (_T3,)),
                            ("foot_skating", "Foot skating ↓", (_T3, _T4)), ("skating_ratio", "Skating ratio ↓", (_T3,))):
    register_metric(MetricSpec(_k, _label, lambda rec, ctx, k=_k: rec[k].mean(), (_k,), _tables))
# the share of frames whose pelvis lies inside the local scene grid; colliding frames that touch furniture
register_metric(MetricSpec("grid_coverage", "in grid ↑", lambda rec, ctx: _share(rec, "inside_frames", "valid_frames"),
                           ("inside_frames", "valid_frames"), (_T1, _T4)))
register_metric(MetricSpec("furniture_share", "at furniture",
                           lambda rec, ctx: _share(rec, "furniture_frames", "colliding_frames"),
                           ("furniture_frames", "colliding_frames"), (_T1,)))
# the first frame's pelvis from the entry's start (x, z): mean and 90th percentile over clips
register_metric(MetricSpec("start_offset", "start offset (m) ↓", lambda rec, ctx: rec["start_offset"].mean(),
                           ("start_offset",), (_T1,)))
register_metric(MetricSpec("start_offset_p90", "p90 (m) ↓", lambda rec, ctx: np.quantile(rec["start_offset"], 0.9),
                           ("start_offset",), (_T1,)))
register_metric(MetricSpec("seconds_per_sample", "s/sample ↓", lambda rec, ctx: float(rec["seconds"]) / len(
    rec["lengths"] if "lengths" in rec else rec["motion_emb"]) if float(rec["seconds"]) > 0 else None,
    ("seconds",), TABLES, last=True))
