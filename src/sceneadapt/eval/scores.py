"""Metrics of one (method row, replication) from its saved per-sample arrays, the mean ± 95%
interval over replications, and the paper's claims checked against the rows.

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
SCENE_KEYS = ("cfr", "mmp", "jcr", "zr", "p50", "p90", "grid_coverage")
INBETWEEN_KEYS = ("mjpe_key", "mjpe_key_local", "mjpe_all", "foot_skating", "skating_ratio")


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
    return out


def inbetween_metrics(rec: dict[str, np.ndarray]) -> dict[str, float]:
    """MJPE key/all (m, mean over clips; key also root-relative, where the record has it), foot
    skating and skating ratio (mean over clips)."""
    has = rec["has_key"].astype(bool)
    out = {"mjpe_key": float(rec["mjpe_key"][has].mean()) if has.any() else float("nan"),
           "mjpe_all": float(rec["mjpe_all"].mean()), "foot_skating": float(rec["foot_skating"].mean()),
           "skating_ratio": float(rec["skating_ratio"].mean())}
    if "mjpe_key_local" in rec:  # records written before it existed lack it
        out["mjpe_key_local"] = float(rec["mjpe_key_local"][has].mean()) if has.any() else float("nan")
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


# --------------------------------------------------------------------------- claims
def _m(row: dict | None, key: str) -> float | None:
    if row is None:
        return None
    s = row["metrics"].get(key)
    return None if s is None or s["mean"] is None else s["mean"]


def _fmt(row: dict, key: str) -> str:
    s = row["metrics"][key]
    return f"{s['mean']:.3f} ± {s['ci']:.3f}"


def _overlap(a: dict, b: dict, key: str) -> bool:
    sa, sb = a["metrics"][key], b["metrics"][key]
    return abs(sa["mean"] - sb["mean"]) <= sa["ci"] + sb["ci"]


def _claim(text: str, ok: bool | None, evidence: str, noise: bool = False, *, metric: str = "",
           threshold: str = "") -> dict[str, str]:
    """Status: "reproduced" (the direction holds and the compared 95% intervals are apart),
    "within noise" (it holds but they overlap), "not reproduced", or "not evaluated"."""
    if ok is None:
        status = "not evaluated"
    elif not ok:
        status = "not reproduced"
    else:
        status = "within noise" if noise else "reproduced"
    if ok and noise:
        evidence += " The direction holds, but the 95% intervals overlap: more replications/samples would settle it."
    return {"claim": text, "metric": metric, "threshold": threshold, "status": status, "evidence": evidence}


REAL_CFR_RANGE = (0.25, 0.40)  # real motion at the start poses: MDM's regime in TRUMANS (~0.30, Table 1)
MIN_GRID_COVERAGE = 0.95  # share of frames whose pelvis the local grid holds


def check_claims(scene_rows: list[dict], inbetween_rows: list[dict],
                 scene_inbetween_rows: list[dict] = ()) -> list[dict[str, str]]:
    """The paper's claims (Tables 1, 3 and 4) and the world's calibration against this run's rows, stated plainly."""
    by_role = lambda rows, role: [r for r in rows if r.get("role") == role]  # noqa: E731
    real = next(iter(by_role(scene_rows, "real")), None)
    shuffled = next(iter(by_role(scene_rows, "shuffled")), None)
    stage0 = next(iter(by_role(scene_rows, "stage0")), None)
    sweep = sorted(by_role(scene_rows, "sceneadapt"), key=lambda r: r["w_s"])
    claims = _world_claims(real)
    if real and shuffled and _m(real, "fid") is not None and _m(shuffled, "fid") is not None:
        chance = 3 / RP_BATCH
        ratio = _m(real, "fid") / max(_m(shuffled, "fid"), 1e-12)
        ok = _m(real, "rp3") >= 3 * chance and ratio < 0.5
        claims.append(_claim(
            "The evaluator separates real motion: real R-P top-3 well above chance (≥ 3× the 3/32 chance) and "
            "FID(real test vs real train) small next to FID(feature-shuffled real vs real train) (< 1/2 of it; with few "
            "samples FID has a large small-sample floor, which the real row measures).", ok,
            f"R-P@3 real {_fmt(real, 'rp3')} (chance {chance:.3f}); FID test-vs-train {_fmt(real, 'fid')} vs "
            f"feature-shuffled {_fmt(shuffled, 'fid')} (ratio {ratio:.2f}).",
                metric='R-P@3; FID ratio', threshold='R-P@3 ≥ 3 × 3/32; FID(real)/FID(shuffled) < 0.5'))
    in_time = next(iter(by_role(scene_rows, "shuffled_time")), None)
    if real and in_time and _m(real, "fid") is not None and _m(in_time, "fid") is not None:
        ok = _m(in_time, "fid") > 2 * _m(real, "fid") and _m(in_time, "rp3") < _m(real, "rp3")
        claims.append(_claim(
            "The evaluator sees temporal order: frames shuffled in time raise FID (> 2× real's) and lower R-P top-3.",
            ok, f"FID {_fmt(in_time, 'fid')} vs real {_fmt(real, 'fid')}; R-P@3 {_fmt(in_time, 'rp3')} vs "
                f"{_fmt(real, 'rp3')}. (Not a claim of the paper: it says how far FID can be trusted to see jitter.)",
            _overlap(in_time, real, "rp3"), metric='FID, R-P@3', threshold="FID > 2 × real's; R-P@3 < real's"))
    if len(sweep) >= 2:
        parts, falls, noise = [], [], False
        for key in ("cfr", "mmp", "jcr"):
            vals = [_m(r, key) for r in sweep]
            falls.append(all(b <= a for a, b in zip(vals, vals[1:])) and vals[-1] < vals[0])
            noise |= _overlap(sweep[0], sweep[-1], key)
            parts.append(f"{key.upper()} " + " → ".join(f"{v:.3f}" for v in vals))
        grid = ", ".join(f"{r['w_s']:g}" for r in sweep)
        claims.append(_claim(f"CFR, MMP and JCR fall as w_s rises ({grid}).", all(falls), "; ".join(parts) + ".", noise,
            metric='CFR, MMP, JCR over w_s', threshold='non-increasing, last < first'))
    else:
        claims.append(_claim("CFR, MMP and JCR fall as w_s rises.", None, "No SceneAdapt sweep in this run.",
            metric='CFR, MMP, JCR over w_s', threshold='non-increasing, last < first'))
    high = [r for r in sweep if r["w_s"] >= 0.5]
    if stage0 and high:
        ok = all(_m(r, "cfr") < _m(stage0, "cfr") for r in high)
        claims.append(_claim(
            "SceneAdapt at w_s ≥ 0.5 collides less than Stage 0 (CFR).", ok,
            f"Stage 0 CFR {_fmt(stage0, 'cfr')}; " + "; ".join(f"w_s={r['w_s']:g}: {_fmt(r, 'cfr')}" for r in high) + ".",
            any(_overlap(r, stage0, "cfr") for r in high), metric='CFR', threshold="< Stage 0's at every w_s ≥ 0.5"))
    else:
        claims.append(_claim("SceneAdapt at w_s ≥ 0.5 collides less than Stage 0.", None, "Needs Stage 0 and w_s ≥ 0.5 rows.",
            metric='CFR', threshold="< Stage 0's at every w_s ≥ 0.5"))
    half = next((r for r in sweep if abs(r["w_s"] - 0.5) < 1e-9), None)
    if stage0 and half:
        keep = _m(half, "rp3") / max(_m(stage0, "rp3"), 1e-12)
        ok = keep >= 0.9 and _m(half, "cfr") < _m(stage0, "cfr")
        claims.append(_claim(
            "SceneAdapt at w_s = 0.5 keeps ≥ 90% of Stage 0's R-P top-3 while lowering CFR.", ok,
            f"R-P@3 {_fmt(half, 'rp3')} vs Stage 0 {_fmt(stage0, 'rp3')} ({100 * keep:.0f}%); CFR {_fmt(half, 'cfr')} "
            f"vs {_fmt(stage0, 'cfr')}.", _overlap(half, stage0, "cfr"), metric='R-P@3 ratio; CFR', threshold="R-P@3 ≥ 90% of Stage 0's; CFR < Stage 0's"))
    else:
        claims.append(_claim("SceneAdapt at w_s = 0.5 keeps ≥ 90% of Stage 0's R-P top-3 while lowering CFR.", None,
                             "Needs Stage 0 and a w_s = 0.5 row.", metric='R-P@3 ratio; CFR', threshold="R-P@3 ≥ 90% of Stage 0's; CFR < Stage 0's"))
    if stage0 and real:
        ratio = _m(stage0, "rp3") / max(_m(real, "rp3"), 1e-12)
        claims.append(_claim("Stage 0's R-P top-3 is close to real motion's (within 10%).", ratio >= 0.9,
                             f"Stage 0 {_fmt(stage0, 'rp3')} vs real {_fmt(real, 'rp3')} ({100 * ratio:.0f}%).",
                                 metric='R-P@3 ratio', threshold="≥ 90% of real motion's"))
    for single in by_role(scene_rows, "single_stage"):
        twin = next((r for r in sweep if abs(r["w_s"] - single["w_s"]) < 1e-9), None)
        if twin is None:
            continue
        ok = _m(single, "rp3") < _m(twin, "rp3") and _m(single, "fid") > _m(twin, "fid")
        claims.append(_claim(
            f"Without Stage 1 (single-stage SceneCo) text-to-motion degrades: lower R-P top-3 and higher FID than "
            f"SceneAdapt at w_s = {single['w_s']:g} (Table 6).", ok,
            f"R-P@3 {_fmt(single, 'rp3')} vs {_fmt(twin, 'rp3')}; FID {_fmt(single, 'fid')} vs {_fmt(twin, 'fid')}.",
            _overlap(single, twin, "rp3") or _overlap(single, twin, "fid"), metric='R-P@3; FID', threshold="R-P@3 < SceneAdapt's; FID > SceneAdapt's"))
    claims += _inbetween_claims(inbetween_rows)
    claims += _scene_inbetween_claims(list(scene_inbetween_rows))
    return claims


def _world_claims(real: dict | None) -> list[dict[str, str]]:
    """Whether the scenes can measure scene-awareness at all (docs/scene.md): real motion collides as MDM's
    does in TRUMANS, and the local grid holds where the motion goes."""
    if real is None or _m(real, "cfr") is None:  # a run without real-motion rows checks no world
        return []
    lo, hi = REAL_CFR_RANGE
    out = [_claim(f"The world measures collisions: real motion at the start poses collides on {lo:.0%}–{hi:.0%} of its "
                  "frames (MDM in TRUMANS rooms: ~30%, the paper's Table 1).", lo <= _m(real, "cfr") <= hi,
                  f"Real-motion CFR {_fmt(real, 'cfr')}.", metric='CFR (real motion)', threshold='in [0.25, 0.40]')]
    if _m(real, "grid_coverage") is not None:
        out.append(_claim(f"The local scene grid holds the motion: ≥ {MIN_GRID_COVERAGE:.0%} of real-motion frames have "
                          "the pelvis inside it.", _m(real, "grid_coverage") >= MIN_GRID_COVERAGE,
                          f"Grid coverage {_fmt(real, 'grid_coverage')}.", metric='grid coverage (real motion)', threshold='≥ 0.95'))
    return out


def _scene_inbetween_claims(rows: list[dict]) -> list[dict[str, str]]:
    if not rows:  # no Table 4 in this run
        return []
    role = lambda name: next((r for r in rows if r.get("role") == name), None)  # noqa: E731
    s1, s2 = role("stage1"), role("stage2")
    text = ("Scene-aware inbetweening (Table 4): Stage 2 collides less than Stage 1 on scene clips at the Stage 2 "
            "keyframe stride, 95% intervals apart.")
    if not (s1 and s2) or _m(s1, "cfr") is None:
        return [_claim(text, None, "Needs a Stage 1 CaKey file and a SceneAdapt file (and TRUMANS clips in the split).",
            metric='CFR (Table 4)', threshold='Stage 2 < Stage 1')]
    return [_claim(text, _m(s2, "cfr") < _m(s1, "cfr"),
                   f"CFR Stage 2 {_fmt(s2, 'cfr')} vs Stage 1 {_fmt(s1, 'cfr')}; MJPE(all) {_fmt(s2, 'mjpe_all')} vs "
                   f"{_fmt(s1, 'mjpe_all')} m; MJPE(key) {_fmt(s2, 'mjpe_key')} vs {_fmt(s1, 'mjpe_key')} m"
                   + _root_drift(s1, s2) + ".", _overlap(s1, s2, "cfr"), metric='CFR (Table 4)', threshold='Stage 2 < Stage 1')]


ROOT_DRIFT = 0.2  # m: keyframe error this much above its root-relative part is a misplaced global root


def _root_drift(s1: dict, s2: dict) -> str:
    """Why collisions may not follow the scene: when the keyframes' pose lands (root-relative error small)
    but their global position does not, the whole clip is displaced, into geometry the scene cannot move."""
    parts = []
    for name, row in (("Stage 1", s1), ("Stage 2", s2)):
        key, local = _m(row, "mjpe_key"), _m(row, "mjpe_key_local")
        if key is not None and local is not None and key - local > ROOT_DRIFT:
            parts.append(f"{name} {key:.2f} m at keyframes but {local:.2f} m root-relative")
    if not parts:
        return ""
    return ("; both rows' keyframes land in pose but not in place (" + "; ".join(parts) + "): the whole clip is "
            "displaced globally (the frozen Stage 0's low-noise root drift), so where it collides is set by that "
            "offset more than by the scene")


KEY_MJPE_NEAR_ZERO = 0.05  # m: "keyframe MJPE near zero" (the paper's CaKey: 0.0018 m)


def _inbetween_claims(rows: list[dict]) -> list[dict[str, str]]:
    role = lambda name: next((r for r in rows if r.get("role") == name), None)  # noqa: E731
    imp, lora, cakey, dense = role("imputation"), role("lora"), role("cakey"), role("cakey_dense")
    out = []
    if imp and cakey:
        ok = _m(cakey, "mjpe_all") < _m(imp, "mjpe_all") and _m(cakey, "mjpe_key") <= KEY_MJPE_NEAR_ZERO
        out.append(_claim(
            f"CaKey beats imputation on MJPE(all) and keeps keyframe MJPE near zero (≤ {KEY_MJPE_NEAR_ZERO} m).", ok,
            f"MJPE(all) CaKey {_fmt(cakey, 'mjpe_all')} m vs imputation {_fmt(imp, 'mjpe_all')} m; "
            f"MJPE(key) CaKey {_fmt(cakey, 'mjpe_key')} m"
            + (f" (root-relative {_fmt(cakey, 'mjpe_key_local')} m)" if _m(cakey, "mjpe_key_local") is not None else "")
            + ".", _overlap(cakey, imp, "mjpe_all"), metric='MJPE all; MJPE key', threshold="all: < imputation's; key ≤ 0.05 m"))
    else:
        out.append(_claim("CaKey beats imputation on MJPE(all) with keyframe MJPE near zero.", None,
                          "Needs the imputation and CaKey rows.", metric='MJPE all; MJPE key', threshold="all: < imputation's; key ≤ 0.05 m"))
    if imp and lora and cakey:
        a, lo, c = _m(imp, "mjpe_all"), _m(lora, "mjpe_all"), _m(cakey, "mjpe_all")
        where = "between imputation and CaKey" if c < lo < a else ("better than CaKey" if lo <= c else
                                                                    "worse than imputation" if lo >= a else "elsewhere")
        out.append(_claim("MDM + LoRA sits between imputation and CaKey on MJPE(all) (the paper's ordering).",
                          c < lo < a, f"LoRA {lo:.3f} m lands {where} (imputation {a:.3f}, CaKey {c:.3f}).",
                          _overlap(lora, imp, "mjpe_all") or _overlap(lora, cakey, "mjpe_all"), metric='MJPE all', threshold='CaKey < LoRA < imputation'))
    else:
        out.append(_claim("MDM + LoRA sits between imputation and CaKey on MJPE(all).", None, "Needs the three rows.",
            metric='MJPE all', threshold='CaKey < LoRA < imputation'))
    if dense and cakey:
        ok = _m(dense, "mjpe_all") > _m(cakey, "mjpe_all")
        out.append(_claim("Without sparse modulation (sparse=False) the non-keyframe motion degrades.", ok,
                          f"MJPE(all) {_fmt(dense, 'mjpe_all')} m vs CaKey {_fmt(cakey, 'mjpe_all')} m; FID "
                          f"{_fmt(dense, 'fid')} vs {_fmt(cakey, 'fid')}; foot skating {_fmt(dense, 'foot_skating')} "
                          f"vs {_fmt(cakey, 'foot_skating')}.", _overlap(dense, cakey, "mjpe_all"), metric='MJPE all', threshold='dense > CaKey'))
    else:
        out.append(_claim("Without sparse modulation (sparse=False) the non-keyframe motion degrades.", None,
                          "No sparse=False CaKey ablation file in the recipe.", metric='MJPE all', threshold='dense > CaKey'))
    return out
