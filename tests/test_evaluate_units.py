"""Fast pieces of ``sceneadapt evaluate`` without models: the 95% interval, metrics from per-sample
arrays against the torchmetrics classes, the claims' verdicts, recipe validation and the report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from sceneadapt.errors import InputError
from sceneadapt.eval.claims import check_claims
from sceneadapt.eval.recipe import DataPaths, EvalRecipe, EvalSetSpec, EvaluatorSpec, SamplingSpec, load_recipe
from sceneadapt.eval.report import cell, main_table, write_report
from sceneadapt.eval.registry import RecordContext, record_metrics
from sceneadapt.eval.scores import aggregate, summarize


def test_interval_is_1_96_std_over_sqrt_reps_and_skips_missing():
    s = summarize([1.0, 2.0, 4.0])
    assert s["mean"] == pytest.approx(7 / 3)
    assert s["ci"] == pytest.approx(1.96 * np.std([1.0, 2.0, 4.0]) / np.sqrt(3))
    assert summarize([float("nan"), 3.0]) == {"mean": 3.0, "ci": 0.0, "values": [None, 3.0]}
    assert summarize([None, None])["mean"] is None
    agg = aggregate([{"a": 1.0}, {"a": 3.0, "b": 2.0}])
    assert agg["a"]["mean"] == 2.0 and agg["b"]["values"] == [None, 2.0]
    assert cell(agg["a"]) == f"2.000 ± {1.96 * 1.0 / np.sqrt(2):.3f}" and cell(None) == "–"
    assert cell({"mean": 0.5, "ci": 0.0, "values": [0.5]}) == "0.500"  # one replication: no interval shown


def test_record_metrics_match_the_metric_classes():
    from sceneadapt.metrics import FID, Diversity, MMDist, RPrecision

    g = np.random.default_rng(0)
    t, m = g.normal(size=(70, 8)).astype(np.float32), g.normal(size=(70, 8)).astype(np.float32)
    ref = g.normal(size=(50, 8)).astype(np.float32)
    rec = {"text_emb": t, "motion_emb": m, "valid_frames": np.array([10, 20]), "colliding_frames": np.array([2, 0]),
           "depth_sum": np.array([0.3, 0.0]), "joint_fraction_sum": np.array([0.5, 0.0]),
           "colliding_depth": np.array([0.1, 0.2]), "seconds": np.array(7.0)}
    out = record_metrics(rec, RecordContext(ref, seed=3, diversity_pairs=300))
    rp = RPrecision(top_k=3, seed=3)
    rp.update(torch.from_numpy(t), torch.from_numpy(m))
    np.testing.assert_allclose(rp.compute().numpy(), [out["rp1"], out["rp2"], out["rp3"]])
    fid = FID()
    fid.update(torch.from_numpy(ref), real=True)
    fid.update(torch.from_numpy(m), real=False)
    assert out["fid"] == pytest.approx(float(fid.compute()))
    mm = MMDist()
    mm.update(torch.from_numpy(t), torch.from_numpy(m))
    assert out["mmdist"] == pytest.approx(float(mm.compute()))
    div = Diversity(pairs=69, seed=3)  # 300 pairs need > 300 samples: capped at N - 1
    div.update(torch.from_numpy(m))
    assert out["diversity"] == pytest.approx(float(div.compute()))
    assert (out["cfr"], out["mmp"], out["jcr"]) == pytest.approx((2 / 30, 0.15, 0.25))
    # two colliding frames of depths 0.1, 0.2 m among 30 valid ones: 28/30 free, linear percentiles
    assert (out["zr"], out["p50"], out["p90"]) == pytest.approx((100 * 28 / 30, 0.15, 0.19))
    assert out["seconds_per_sample"] == pytest.approx(0.1)
    none = record_metrics({**rec, "colliding_frames": np.array([0, 0]), "colliding_depth": np.zeros(0)}, RecordContext(ref))
    assert none["mmp"] == 0.0 and none["zr"] == 100.0 and none["p90"] == 0.0


def _row(name: str, role: str, w_s=None, **metrics) -> dict:
    return {"name": name, "role": role, "w_s": w_s,
            "metrics": {k: {"mean": v[0], "ci": v[1], "values": [v[0]] * 3} for k, v in metrics.items()}}


def _scene_rows(cfr_by_ws: dict[float, float], ci: float = 0.005, rp_half: float = 0.72) -> list[dict]:
    rows = [_row("real", "real", rp3=(0.8, 0.01), fid=(0.05, 0.01)),
            _row("shuffled", "shuffled", rp3=(0.2, 0.01), fid=(5.0, 0.1)),
            _row("in time", "shuffled_time", rp3=(0.5, 0.01), fid=(1.0, 0.1)),
            _row("Stage 0", "stage0", rp3=(0.75, 0.01), fid=(0.5, 0.1), cfr=(0.30, ci), mmp=(0.3, ci), jcr=(0.3, ci))]
    for w, c in cfr_by_ws.items():
        rows.append(_row(f"SA {w}", "sceneadapt", w_s=w, rp3=(rp_half if w == 0.5 else 0.75 if w == 0 else 0.7, 0.01), fid=(1.0, 0.1),
                         cfr=(c, ci), mmp=(c, ci), jcr=(c, ci)))
    return rows


def _status(claims: list[dict], start: str) -> str:
    return next(c["status"] for c in claims if c["claim"].startswith(start))


def test_claims_reproduced_within_noise_and_not_reproduced():
    falling = _scene_rows({0.0: 0.29, 0.5: 0.2, 1.0: 0.1, 2.0: 0.05})
    ib = [_row("imp", "imputation", mjpe_all=(0.7, 0.01), mjpe_key=(0.0, 0.0)),
          _row("lora", "lora", mjpe_all=(0.2, 0.01), mjpe_key=(0.05, 0.0)),
          _row("cakey", "cakey", mjpe_all=(0.05, 0.01), mjpe_key=(0.002, 0.0)),
          _row("dense", "cakey_dense", mjpe_all=(0.6, 0.01), mjpe_key=(0.001, 0.0), fid=(9.0, 1.0),
               foot_skating=(0.1, 0.0))]
    ib[2]["metrics"].update(_row("", "", fid=(0.1, 0.0), foot_skating=(0.05, 0.0))["metrics"])
    claims = check_claims(falling, ib)
    assert {c["status"] for c in claims} == {"reproduced"}, claims
    # the same direction inside overlapping intervals is reported as within noise, not as reproduced
    noisy = check_claims(_scene_rows({0.0: 0.30, 0.5: 0.295, 1.0: 0.29}, ci=0.05), [])
    assert _status(noisy, "CFR, MMP and JCR fall") == "within noise"
    assert _status(noisy, "SceneAdapt at w_s ≥ 0.5") == "within noise"
    rising = check_claims(_scene_rows({0.0: 0.2, 0.5: 0.25, 1.0: 0.31}), [])
    assert _status(rising, "CFR, MMP and JCR fall") == "not reproduced"
    assert _status(rising, "SceneAdapt at w_s ≥ 0.5") == "not reproduced"
    low_rp = check_claims(_scene_rows({0.0: 0.29, 0.5: 0.2}, rp_half=0.6), [])
    assert _status(low_rp, "SceneAdapt at w_s = 0.5 keeps") == "not reproduced"
    assert _status(low_rp, "CaKey beats imputation") == "not evaluated"
    assert _status(low_rp, "Without sparse modulation") == "not evaluated"
    # the ordering's evidence names the root-relative part of MJPE(all) where the rows have it
    ib[1]["metrics"].update(_row("", "", mjpe_all_local=(0.04, 0.0))["metrics"])
    ib[2]["metrics"].update(_row("", "", mjpe_all_local=(0.03, 0.0))["metrics"])
    ordering = next(c for c in check_claims(falling, ib) if c["claim"].startswith("MDM + LoRA sits"))
    assert "root-relative MJPE(all) cakey 0.030 ± 0.000 vs lora 0.040 ± 0.000 m" in ordering["evidence"]


def test_world_table4_and_single_stage_claims_come_from_the_same_table():
    """Every claim is a row of claims.claim_table / TABLE4 checked by evaluate_claim: the world's calibration,
    the single-stage ablation (one claim per w_s with a SceneAdapt twin) and Table 4 with its diagnosis."""
    from sceneadapt.eval.claims import TABLE4, ClaimSpec, Test, claim_table, evaluate_claim

    rows = _scene_rows({0.0: 0.29, 0.5: 0.2})
    rows[0]["metrics"].update(_row("", "", cfr=(0.31, 0.01), grid_coverage=(0.97, 0.01))["metrics"])
    rows.append(_row("single", "single_stage", w_s=0.5, rp3=(0.5, 0.01), fid=(3.0, 0.1)))
    t4 = [_row("Stage 1", "stage1", cfr=(0.16, 0.01), mjpe_all=(0.4, 0.01), mjpe_key=(0.5, 0.01), mjpe_key_local=(0.05, 0.01)),
          _row("Stage 2", "stage2", cfr=(0.23, 0.01), mjpe_all=(0.4, 0.01), mjpe_key=(0.6, 0.01), mjpe_key_local=(0.06, 0.01))]
    claims = check_claims(rows, [], t4)
    assert _status(claims, "The world measures collisions") == "reproduced"
    assert _status(claims, "The local scene grid holds") == "reproduced"
    assert _status(claims, "Without Stage 1 (single-stage SceneCo)") == "reproduced"
    table4 = next(c for c in claims if c["claim"].startswith("Scene-aware inbetweening (Table 4)"))
    assert table4["status"] == "not reproduced" and (table4["metric"], table4["threshold"]) == ("CFR (Table 4)", "Stage 2 < Stage 1")
    assert "keyframes land in pose but not in place" in table4["evidence"]
    assert "Stage 1 0.50 m at keyframes but 0.05 m root-relative" in table4["evidence"]
    assert check_claims(rows, [], [])[-1]["claim"].startswith("Without sparse modulation")  # no Table 4 rows: no claim
    assert len(claim_table([0.0, 0.5], [0.5])) == len(claim_table([], [])) + 1  # the per-w_s single-stage claim
    # a spec is data: a new claim needs no new code
    spec = ClaimSpec("Stage 0 keeps FID under 1.", "FID", "< 1", (Test("fid", ("stage0",), "<", 1.0),))
    assert evaluate_claim(spec, {"stage0": rows[3]})["status"] == "reproduced"
    assert evaluate_claim(spec, {})["status"] == "not evaluated"
    assert TABLE4.tests[0].rows == ("stage2", "stage1")


def test_table1_shape_ablation_and_any_of_claims():
    """The paper's claims the demo checks: CFR halved over the sweep with intervals apart, w_s = 0 keeping
    Stage 0's R-P@3, patch tokens beating the class token on CFR, and the dense CaKey losing FID *or* R-P."""
    halved = check_claims(_scene_rows({0.0: 0.30, 1.0: 0.2, 2.0: 0.14}), [])
    assert _status(halved, "Scene guidance halves collisions") == "reproduced"
    assert _status(halved, "SceneAdapt at w_s = 0 keeps Stage 0") == "reproduced"
    assert _status(check_claims(_scene_rows({0.0: 0.30, 2.0: 0.16}), []), "Scene guidance halves") == "not reproduced"
    assert _status(check_claims(_scene_rows({0.0: 0.30, 2.0: 0.14}, ci=0.1), []), "Scene guidance halves") == "within noise"
    assert _status(check_claims(_scene_rows({0.5: 0.3, 1.0: 0.2}), []), "Scene guidance halves") == "not evaluated"
    low0 = _scene_rows({0.0: 0.30, 2.0: 0.1})
    low0[4]["metrics"]["rp3"] = {"mean": 0.73, "ci": 0.01, "values": [0.73] * 3}  # below 0.75 - 0.01
    assert _status(check_claims(low0, []), "SceneAdapt at w_s = 0 keeps Stage 0") == "not reproduced"
    rows = _scene_rows({0.0: 0.30, 0.5: 0.2}) + [_row("class", "class_token", w_s=0.5, cfr=(0.28, 0.01))]
    assert _status(check_claims(rows, []), "SceneCo's patch tokens beat the ViT's class token") == "reproduced"
    rows[-1]["metrics"]["cfr"]["mean"] = 0.15
    assert _status(check_claims(rows, []), "SceneCo's patch tokens beat") == "not reproduced"
    # sparser keyframes "do not hurt": CFR not above SceneAdapt's interval at the same w_s (lower is better)
    base = _scene_rows({0.0: 0.30, 0.5: 0.2})  # SceneAdapt@0.5: CFR 0.2 ± its ci
    top = base[-1]["metrics"]["cfr"]["mean"] + base[-1]["metrics"]["cfr"]["ci"]
    for cfr, status in ((0.1, "reproduced"), (top - 1e-6, "reproduced"), (top + 1e-3, "not reproduced")):
        sparse = _row("stride 80", "sparse_stride", w_s=0.5, cfr=(cfr, 0.01))
        assert _status(check_claims(base + [sparse], []), "Sparser Stage 2 keyframes do not hurt") == status, cfr
    alone = _row("stride 80", "sparse_stride", w_s=1.0, cfr=(0.1, 0.01))  # no SceneAdapt row at its w_s: no claim
    assert not any(c["claim"].startswith("Sparser") for c in check_claims(base + [alone], []))
    cakey = _row("cakey", "cakey", fid=(0.4, 0.01), rp3=(0.7, 0.01), mjpe_all=(0.6, 0.01), mjpe_key=(0.5, 0.0))
    for dense_fid, dense_rp, status in ((0.5, 0.7, "reproduced"), (0.4, 0.6, "reproduced"), (0.3, 0.8, "not reproduced"),
                                        (0.405, 0.7, "within noise")):
        dense = _row("dense", "cakey_dense", fid=(dense_fid, 0.01), rp3=(dense_rp, 0.01), mjpe_all=(0.7, 0.01))
        assert _status(check_claims([], [cakey, dense]), "Without sparse modulation") == status, (dense_fid, dense_rp)
    only_fid = _row("dense", "cakey_dense", fid=(0.5, 0.01), mjpe_all=(0.7, 0.01))  # no R-P measured: FID decides
    assert _status(check_claims([], [cakey, only_fid]), "Without sparse modulation") == "reproduced"


def test_scene_term_claim_compares_the_no_text_rows():
    """The scene term's premise: with no text, D(∅,S) collides less than D(∅,∅); left out without those rows."""
    base = _scene_rows({0.0: 0.30, 1.0: 0.2})
    claim = "The scene-conditional model avoids the scene"
    assert not any(c["claim"].startswith(claim) for c in check_claims(base, []))
    for scene_cfr, ci, status in ((0.10, 0.01, "reproduced"), (0.22, 0.02, "within noise"), (0.25, 0.01, "not reproduced")):
        rows = base + [_row("null", "scene_term_null", cfr=(0.25, ci)), _row("scene", "scene_term", cfr=(scene_cfr, ci))]
        got = next(c for c in check_claims(rows, []) if c["claim"].startswith(claim))
        assert got["status"] == status, scene_cfr
        assert (got["metric"], got["threshold"]) == ("CFR (no text)", "D(∅,S) < D(∅,∅)")


def test_scene_reading_claim_compares_own_and_other_room():
    """The control: D(∅,S) given the entry's own grid collides less than D(∅,S′) given another room's."""
    base = _scene_rows({0.0: 0.30, 1.0: 0.2}) + [_row("scene", "scene_term", cfr=(0.10, 0.01))]
    claim = "The scene-conditional model reads this scene"
    assert not any(c["claim"].startswith(claim) for c in check_claims(base, []))
    for other_cfr, ci, status in ((0.20, 0.01, "reproduced"), (0.11, 0.02, "within noise"), (0.09, 0.01, "not reproduced")):
        got = next(c for c in check_claims(base + [_row("other", "scene_term_other", cfr=(other_cfr, ci))], [])
                   if c["claim"].startswith(claim))
        assert got["status"] == status, other_cfr
        assert (got["metric"], got["threshold"]) == ("CFR (no text)", "D(∅,S) < D(∅,S′)")


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_recipe_validation_and_overrides(tmp_path):
    base = "stage0: s.ckpt\nout: o\nevalset: {path: es.json}\ndata: {world: w}\n"
    r = load_recipe(_write(tmp_path / "a.yaml", base + "evaluator: e.ckpt\nw_s: [0, 1]\n"), {"protocol.replications": 3})
    assert r.data.humanml3d == "w/humanml3d" and r.w_s == (0.0, 1.0) and r.protocol.replications == 3
    assert r.evaluator == EvaluatorSpec("e.ckpt", "contrastive")  # a bare path is a contrastive evaluator
    assert load_recipe(_write(tmp_path / "d.yaml", base + "evaluator: e.ckpt\n")).w_s == (0.0, 0.3, 0.5, 1.0, 2.0)
    bad = {
        "w_s: [0, -1]\n": "w_s[1] must be a finite number >= 0",
        "w_s: [.nan]\n": "w_s[0] must be a finite number",
        "protocol: {num_samples: 31}\n": "protocol.num_samples must be a finite number >= 32",
        "sampling: {steps: 2.5}\n": 'key "sampling.steps": Expected a <class \'int\'>',
        "scene: {extra: [{name: x}]}\n": "required: adapters",
        "scene: {extra: [{name: '', adapters: y}]}\n": "needs a name and an adapters file",
        "inbetween: {extra: [{name: x, adapters: y, weight: 1}]}\n": "Option 'weight' is not accepted",
        "colour: red\n": "unknown key: option 'colour'",
        "evaluator: {kind: onnx, path: e}\n": "evaluator",
    }
    for extra, msg in bad.items():
        with pytest.raises(InputError, match=msg.replace("[", r"\[").replace("]", r"\]")) as e:
            load_recipe(_write(tmp_path / "b.yaml", base + ("" if extra.startswith("evaluator") else "evaluator: e.ckpt\n") + extra))
        assert str(tmp_path / "b.yaml") in str(e.value)
    # a world check (no stage0, no evaluator) is a recipe; model rows without their base, a Stage 0
    # without an evaluator, and a recipe left with no rows at all are not
    world = "out: o\nevalset: {path: es.json}\ndata: {world: w}\n"
    r = load_recipe(_write(tmp_path / "w.yaml", world + "protocol: {max_frames: 120}\n"))
    assert r.stage0 is None and r.evaluator is None and r.protocol.max_frames == 120 and r.required_files() == []
    for text, msg in ((world + "scene: {sceneadapt: a.safetensors}\n", "names scene.sceneadapt but no stage0"),
                      (world + "real_motion: false\n", "no rows at all"),
                      (world + "stage0: s.ckpt\n", "no evaluator"),
                      (world + "scene_inbetween: {split: dev}\n", "scene_inbetween.split"),
                      ("evaluator: e\nout: o\nevalset: {path: es.json}\n", "data needs humanml3d"),
                      ("evaluator: e\nout: o\n", "required: evalset.path")):
        with pytest.raises(InputError, match=msg):
            load_recipe(_write(tmp_path / "c.yaml", text))
    with pytest.raises(InputError, match="not a readable recipe"):
        load_recipe(_write(tmp_path / "y.yaml", "a: [1,\n"))


def test_report_renders_from_results_and_samples(tmp_path):
    rows = _scene_rows({0.0: 0.29, 0.5: 0.2, 1.0: 0.1})
    for r in rows:
        np.savez(tmp_path / f"{r['role']}{r['w_s']}.npz", colliding_depth=np.linspace(0.02, 0.3, 20))
        r["files"] = [{"record": f"{r['role']}{r['w_s']}.npz", "fid_reference": None}]
    results = {
        "recipe": EvalRecipe(out="o", evalset=EvalSetSpec("es.json"), data=DataPaths(world="w"), evaluator="e.ckpt",
                             stage0="s.ckpt", sampling=SamplingSpec(steps=10)).to_dict(),
        "evalset": {"entries": 64}, "protocol": {"replications": 3, "num_samples": 64},
        "timings": {"total_s": 12.0}, "machine": {"summary": "test box"},
        "versions": {"sceneadapt": "0", "torch": "0", "lightning": "0", "numpy": "0"},
        "tables": {"scene_t2m": rows, "inbetween": []}, "claims": check_claims(rows, []), "notes": ["a note"],
    }
    paths = write_report(results, tmp_path)
    md = paths["markdown"].read_text()
    assert "| SA 0.5 |" in md and "0.200 ± 0.005" in md and "Table 3" not in md and "- a note" in md
    assert {"scene_vs_ws", "text_vs_ws", "depth_hist"} <= set(paths)
    assert "<table>" in paths["html"].read_text() and "SA 0.5" in main_table(results)
    # the trade-off plot needs only the rows; the claims are one table (claim, metric, threshold, measured, verdict)
    assert "tradeoff" in paths and "| Claim | Metric | Threshold | Measured | Verdict |" in md
    json.dumps(results, allow_nan=False)  # everything the report reads is JSON-clean


def test_batched_relative_conversion_equals_per_clip_conversion():
    from sceneadapt.eval.data import to_relative
    from sceneadapt.motion import to_rel_root

    g = torch.Generator().manual_seed(0)
    x = torch.randn(4, 30, 263, generator=g)
    x[:, :, 0] = torch.cumsum(0.05 * torch.randn(4, 30, generator=g), 1)  # a turning root
    lengths = torch.tensor([30, 17, 2, 1])
    x = x.masked_fill(~(torch.arange(30)[None, :] < lengths[:, None])[..., None], 0.0)
    out = to_relative(x, lengths)
    for i, n in enumerate(lengths.tolist()):
        torch.testing.assert_close(out[i, :n], to_rel_root(x[i, :n]))
        assert out[i, n:].abs().sum() == 0


def test_inbetween_scores_split_a_misplaced_root_from_a_wrong_pose():
    """A clip moved 0.3 m as a whole has MJPE key and all 0.3 m and root-relative MJPEs 0; a bent arm is the reverse case."""
    from sceneadapt.eval.per_sample import inbetween_scores

    torch.manual_seed(0)
    gt = torch.randn(2, 30, 22, 3)
    key = torch.zeros(2, 30, dtype=torch.bool)
    key[:, ::10] = True
    lengths = torch.tensor([30, 25])
    shifted = inbetween_scores(gt + torch.tensor([0.3, 0.0, 0.0]), gt, key, lengths, fps=20.0)
    np.testing.assert_allclose(shifted["mjpe_key"], 0.3, rtol=1e-5)
    np.testing.assert_allclose(shifted["mjpe_key_local"], 0.0, atol=1e-6)
    np.testing.assert_allclose(shifted["mjpe_all"], 0.3, rtol=1e-5)
    np.testing.assert_allclose(shifted["mjpe_all_local"], 0.0, atol=1e-6)
    bent = gt.clone()
    bent[:, :, 20] += torch.tensor([0.0, 0.22, 0.0])  # one wrist, 22 cm: 1 cm per joint on average
    posed = inbetween_scores(bent, gt, key, lengths, fps=20.0)
    np.testing.assert_allclose(posed["mjpe_key_local"], 0.01, rtol=1e-5)
    np.testing.assert_allclose(posed["mjpe_key"], posed["mjpe_key_local"], rtol=1e-6)
    np.testing.assert_allclose(posed["mjpe_all_local"], 0.01, rtol=1e-5)


def test_other_room_partners_and_the_control_rows_grids():
    """Each entry's partner is the next entry (cyclic) in another room, −1 with one room only; the D(∅,S′) row's
    batch carries the partners' local grids, every other row's the entries' own (the same text, lengths, seed)."""
    from types import SimpleNamespace as NS

    from sceneadapt.eval.scenes import other_room_partners
    from sceneadapt.eval.runner import Evaluation

    rooms = ["a", "a", "b", "c", "a"]
    partners = other_room_partners([NS(scene=r) for r in rooms])
    assert partners.tolist() == [2, 2, 3, 4, 2]
    assert all(rooms[j] != rooms[i] for i, j in enumerate(partners))
    assert other_room_partners([NS(scene="a")] * 3).tolist() == [-1, -1, -1]

    class Grids:
        def local_grids(self, entries, ids, spec):
            assert [e.scene for e in entries] == [rooms[i] for i in ids]
            return torch.tensor(ids, dtype=torch.float32)[:, None]

    ev = Evaluation.__new__(Evaluation)
    ev.gen_text = torch.arange(5.0)[:, None]
    ev.real = NS(lengths=np.arange(40, 45), entries=[NS(scene=r) for r in rooms])
    ev.scenes, ev.partners, model = Grids(), partners, NS(grid_spec="spec")
    chunk = np.array([4, 0, 3])
    own, other = ev.scene_batch(chunk, 7, model), ev.scene_batch(chunk, 7, model, other_room=True)
    assert own["grids"]["spec"][:, 0].tolist() == [4, 0, 3] and other["grids"]["spec"][:, 0].tolist() == [2, 2, 4]
    assert torch.equal(own["text"], other["text"]) and torch.equal(own["lengths"], other["lengths"]) and own["seed"] == other["seed"] == 7
    assert "grids" not in ev.scene_batch(chunk, 7)  # Stage 0: no scene


def test_set_overrides_any_recipe_key(tmp_path):
    """``evaluate --set KEY=VALUE``: values read as YAML reach the recipe; a malformed setting or an unknown key is
    one line naming it."""
    import argparse

    from sceneadapt.commands.evaluate import _overrides, arguments

    p = argparse.ArgumentParser()
    arguments(p)
    path = _write(tmp_path / "r.yaml", "stage0: s.ckpt\nevaluator: e.ckpt\nout: o\nevalset: {path: es.json}\ndata: {world: w}\n")
    args = p.parse_args(["-c", str(path), "--set", "dno.enabled=true", "--set", "dno.iterations=300",
                         "--set", "dno.replications=2", "--replications", "4"])
    r = load_recipe(path, _overrides(args))
    assert (r.dno.enabled, r.dno.iterations, r.dno.replications, r.protocol.replications) == (True, 300, 2, 4)
    for setting, msg in (("dno.enabled", "expected KEY=VALUE"), ("=3", "expected KEY=VALUE"),
                         ("dno.iterations=[1,", "is not YAML")):
        with pytest.raises(InputError, match=msg):
            _overrides(p.parse_args(["-c", str(path), "--set", setting]))
    with pytest.raises(InputError, match="dno.iterations must be") as e:
        load_recipe(path, _overrides(p.parse_args(["-c", str(path), "--set", "dno.iterations=0"])))
    assert str(path) in str(e.value)
    with pytest.raises(InputError, match="unknown key"):
        load_recipe(path, _overrides(p.parse_args(["-c", str(path), "--set", "dno.colour=red"])))
