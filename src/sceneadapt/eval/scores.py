"""Metrics of one (method row, replication) from its saved per-sample arrays and the mean ± 95%
interval over replications (the claims checked against them: :mod:`sceneadapt.eval.claims`).

Interval (docs/facts.md §5.2, the T2M protocol): ``1.96 · std / √reps`` with the population std
(``np.std``, ddof 0) of the per-replication values, as the reference scripts compute it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from sceneadapt.metrics.functional import diversity, fid, mm_dist, r_precision

RP_BATCH = 32  # docs/facts.md §5.2: R-precision in batches of exactly 32

TEXT_KEYS = ("rp1", "rp2", "rp3", "fid", "mmdist", "diversity")
SCENE_KEYS = ("cfr", "mmp", "jcr", "zr", "p50", "p90", "grid_coverage", "furniture_share", "start_offset",
              "start_offset_p90")
INBETWEEN_KEYS = ("mjpe_key", "mjpe_key_local", "mjpe_all", "mjpe_all_local", "foot_skating", "skating_ratio")


def load_record(path: str | Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def text_metrics(rec: dict[str, np.ndarray], reference_emb: np.ndarray | None, seed: int,
                 diversity_pairs: int) -> dict[str, float]:
    """R-precision top-1..3 (batches of 32, Euclidean), FID against ``reference_emb``, MM-Dist and
    Diversity (``min(diversity_pairs, N − 1)`` pairs) of one record's embeddings."""
    m, t = rec["motion_emb"], rec["text_emb"]
    rp = r_precision(t, m, top_k=3, batch_size=RP_BATCH, seed=seed)
    out = {"rp1": float(rp[0]), "rp2": float(rp[1]), "rp3": float(rp[2]), "mmdist": mm_dist(t, m),
           "diversity": diversity(m, min(diversity_pairs, len(m) - 1), seed)}
    out["fid"] = fid(reference_emb, m) if reference_emb is not None else float("nan")
    return out


def scene_metrics(rec: dict[str, np.ndarray]) -> dict[str, float]:
    """CFR, MMP (m), JCR and ZR (%), P50/P90 (m) from the per-clip collision sums (paper
    "Evaluation Metrics"; empty reductions give 0, ZR 100 %, as :mod:`sceneadapt.metrics.scene`)."""
    valid, coll = float(rec["valid_frames"].sum()), float(rec["colliding_frames"].sum())
    depth = rec["colliding_depth"]
    ratio = lambda a, b: a / b if b > 0 else 0.0  # noqa: E731
    p50, p90 = (np.quantile(depth, [0.5, 0.9]) if depth.size else (0.0, 0.0))
    out = {"cfr": ratio(coll, valid), "mmp": ratio(float(rec["depth_sum"].sum()), coll),
           "jcr": ratio(float(rec["joint_fraction_sum"].sum()), coll), "zr": 100.0 * (1.0 - ratio(coll, valid)),
           "p50": float(p50), "p90": float(p90)}
    if "inside_frames" in rec:  # share of frames whose pelvis is inside the local scene grid
        out["grid_coverage"] = ratio(float(rec["inside_frames"].sum()), valid)
    if "furniture_frames" in rec:  # colliding frames that touch furniture (the embedded world's layout)
        out["furniture_share"] = ratio(float(rec["furniture_frames"].sum()), coll)
    if "start_offset" in rec:  # the first frame's pelvis from the entry's start (x, z), mean and 90th percentile
        off = rec["start_offset"]
        out["start_offset"], out["start_offset_p90"] = float(off.mean()), float(np.quantile(off, 0.9))
    return out


def inbetween_metrics(rec: dict[str, np.ndarray]) -> dict[str, float]:
    """MJPE key/all (m, mean over clips; both also root-relative, where the record has them), foot
    skating and skating ratio (mean over clips)."""
    has = rec["has_key"].astype(bool)
    out = {"mjpe_key": float(rec["mjpe_key"][has].mean()) if has.any() else float("nan"),
           "mjpe_all": float(rec["mjpe_all"].mean()), "foot_skating": float(rec["foot_skating"].mean()),
           "skating_ratio": float(rec["skating_ratio"].mean())}
    if "mjpe_key_local" in rec:  # records written before it existed lack it
        out["mjpe_key_local"] = float(rec["mjpe_key_local"][has].mean()) if has.any() else float("nan")
    if "mjpe_all_local" in rec:
        out["mjpe_all_local"] = float(rec["mjpe_all_local"].mean())
    return out


def record_metrics(rec: dict[str, np.ndarray], reference_emb: np.ndarray | None, seed: int,
                   diversity_pairs: int) -> dict[str, float]:
    """Every metric a record has the arrays for, plus ``seconds_per_sample`` when timed."""
    out = text_metrics(rec, reference_emb, seed, diversity_pairs) if "motion_emb" in rec else {}
    if "valid_frames" in rec:
        out.update(scene_metrics(rec))
    if "mjpe_all" in rec:
        out.update(inbetween_metrics(rec))
    if "seconds" in rec and float(rec["seconds"]) > 0:
        out["seconds_per_sample"] = float(rec["seconds"]) / len(rec["lengths"] if "lengths" in rec else rec["motion_emb"])
    return out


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
