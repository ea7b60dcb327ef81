"""``sceneadapt evaluate`` end to end on tiny models and the tiny embedded world: results.json schema,
rendered report, every number recomputed from the saved per-sample arrays with the torchmetrics
classes, and bad input (one line, exit 2, nothing written)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from evaluate_fixtures import build_models, write_recipe

from sceneadapt.commands import main

pytestmark = pytest.mark.slow  # one tiny training + one evaluation run (~30-40 s on 2 shared cores)


@pytest.fixture(scope="module")
def run(tiny_world: Path, tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("evaluate")
    files = build_models(tiny_world, root / "models")
    out, evalset = root / "report", root / "evalset.json"
    recipe = write_recipe(root / "eval.yaml", tiny_world, files, out, evalset)
    rc = main(["evaluate", "-c", str(recipe), "--quiet"])
    assert rc == 0
    results = json.loads((out / "results.json").read_text())
    return {"root": root, "files": files, "out": out, "evalset": evalset, "recipe": recipe, "results": results,
            "world": tiny_world}


def _finite_or_none(x) -> bool:
    return x is None or (isinstance(x, (int, float)) and math.isfinite(x))


def test_results_schema_rows_and_finite_values(run, capsys):
    res = run["results"]
    assert res["format"] == "sceneadapt-evaluation" and res["seed"] == 0
    for key in ("torch", "lightning", "sceneadapt", "numpy", "python"):
        assert res["versions"][key]
    assert res["machine"]["cpu_count"] >= 1 and res["machine"]["platform"]
    assert res["machine"]["fp32_gemm_gflops"] > 0 and "GFLOP/s" in res["machine"]["summary"]
    assert res["timings"]["total_s"] > 0 and res["recipe"]["w_s"] == [0.0, 0.5, 1.0]
    scene = {r["name"]: r for r in res["tables"]["scene_t2m"]}
    assert [r["role"] for r in res["tables"]["scene_t2m"]] == ["real", "shuffled", "shuffled_time", "stage0", "sceneadapt",
                                                               "sceneadapt", "sceneadapt", "scene_term_null", "scene_term",
                                                               "single_stage", "sparse_stride"]
    assert "absent ablation: not evaluated" in " ".join(res["notes"])
    roles = [r["role"] for r in res["tables"]["inbetween"]]
    assert roles == ["gt", "imputation", "lora", "cakey", "cakey_dense"]  # sparse=False found from the file's config
    for row in res["tables"]["scene_t2m"] + res["tables"]["inbetween"]:
        assert len(row["files"]) == 2 and len(row["per_replication"]) == 2
        for key, m in row["metrics"].items():
            assert _finite_or_none(m["mean"]) and _finite_or_none(m["ci"]), (row["name"], key)
            assert len(m["values"]) == 2
    for key in ("rp1", "rp2", "rp3", "fid", "mmdist", "diversity", "cfr", "mmp", "jcr", "zr", "p50", "p90",
                "seconds_per_sample"):
        assert scene["MDM (Stage 0)"]["metrics"][key]["mean"] is not None, key
    # SceneCo and CaKey start as the identity: at initialisation w_s changes nothing, SceneAdapt == Stage 0
    s0, sa = scene["MDM (Stage 0)"]["metrics"], scene["SceneAdapt (w_s = 1)"]["metrics"]
    for key in ("cfr", "rp3", "fid"):
        assert sa[key]["mean"] == pytest.approx(s0[key]["mean"], abs=1e-4)
    # the scene term's ends sample with no text (w_t = 0): equal while SceneCo is the identity, and unlike the
    # text-guided rows (the same seeds and entries, so only the guidance differs)
    null, term = scene["SceneAdapt, no text: D(∅,∅)"], scene["SceneAdapt, no text: D(∅,S)"]
    assert null["w_s"] is None and term["w_s"] is None
    for key in ("cfr", "rp3", "fid"):
        assert term["metrics"][key]["mean"] == pytest.approx(null["metrics"][key]["mean"], abs=1e-4)
    # the other-room control needs a second room, which the tiny world lacks: left out with a note, and its claim
    # too (test_evaluate_units checks the partners' grids and the claim)
    assert "D(∅,S′) (another room's grid): not evaluated, every entry is in the same room." in res["notes"]
    with np.load(run["out"] / null["files"][0]["record"]) as a, np.load(run["out"] / scene["SceneAdapt (w_s = 1)"]["files"][0]["record"]) as b:
        assert np.array_equal(a["entry"], b["entry"]) and not np.allclose(a["motion_emb"], b["motion_emb"], atol=1e-4)
    premise = next(c for c in res["claims"] if c["claim"].startswith("The scene-conditional model avoids the scene"))
    assert premise["status"] == "not reproduced"
    assert not any(c["claim"].startswith("The scene-conditional model reads this scene") for c in res["claims"])
    gt = res["tables"]["inbetween"][0]["metrics"]
    assert gt["mjpe_all"]["mean"] == 0.0 and gt["mjpe_key"]["mean"] == 0.0
    imputation = res["tables"]["inbetween"][1]["metrics"]
    assert imputation["mjpe_key"]["mean"] < 1e-5 < imputation["mjpe_all"]["mean"]  # imputed keyframes are exact
    assert gt["mjpe_key_local"]["mean"] == 0.0 and imputation["mjpe_key_local"]["mean"] < 1e-5
    assert {c["status"] for c in res["claims"]} <= {"reproduced", "within noise", "not reproduced", "not evaluated"}
    # + the world's two checks and Table 4's claim
    # + the halving and w_s = 0 claims of the sweep
    # with the single-stage ablation (found from its adapter kinds) and the stride ablation (its training record)
    # + the scene term's premise (the no-text rows), + the start-pose check of every generated row, + the
    # world's furniture share (the embedded world has a layout)
    assert len(res["claims"]) == 19
    start = next(c for c in res["claims"] if c["claim"].startswith("Generated motion starts at its start pose"))
    assert start["status"] == "reproduced", start["evidence"]  # anchored: every first frame exactly at its start
    # Table 4: the scene clips themselves never collide (the world plans them clear of the furniture), sit in
    # their grid and match themselves; SceneCo starts as the identity, so Stage 2 inbetweens as Stage 1 does
    t4 = {r["role"]: r["metrics"] for r in res["tables"]["scene_inbetween"]}
    assert set(t4) == {"scene_gt", "stage1", "stage2"}
    assert t4["scene_gt"]["cfr"]["mean"] == 0.0 and t4["scene_gt"]["mjpe_all"]["mean"] < 1e-6
    assert t4["scene_gt"]["grid_coverage"]["mean"] > 0.95
    # within 1e-4 in fp32; under bf16 autocast (auto on a bf16-native CPU) the three-term batch of Stage 2 and the
    # one-term batch of Stage 1 may run GEMM kernels of other blockings, which round differently (measured
    # here: 4e-4 on MJPE key per replication on an AVX512-BF16 CPU)
    from sceneadapt.precision import resolve_precision

    tol = 1e-4 if resolve_precision("auto", "cpu", "precision") is None else 5e-3
    for key in ("cfr", "mjpe_all", "mjpe_key"):
        assert t4["stage2"][key]["mean"] == pytest.approx(t4["stage1"][key]["mean"], abs=tol), key
    assert 0.0 <= scene["Real motion (test vs train)"]["metrics"]["grid_coverage"]["mean"] <= 1.0


def test_report_files_render_the_tables_and_plots(run):
    out, res = run["out"], run["results"]
    md, page = (out / "report.md").read_text(), (out / "report.html").read_text()
    for row in res["tables"]["scene_t2m"] + res["tables"]["inbetween"]:
        assert row["name"] in md and row["name"].replace("&", "&amp;") in page
    assert "Table 1" in md and "Table 3" in md and "Table 4" in md and "## Claims" in md
    for png in ("scene_vs_ws.png", "text_vs_ws.png", "penetration_depth.png", "tradeoff.png", "family_cfr.png",
                "entry_in_room.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert png in md and png in page
    # page-wide at any number of families (the width is PNG's IHDR field): one bar group a family in width
    # made demo-full's 33 families 4,646 px wide
    assert int.from_bytes((out / "family_cfr.png").read_bytes()[16:20], "big") <= 1000
    s0 = next(r for r in res["tables"]["scene_t2m"] if r["role"] == "stage0")["metrics"]["cfr"]
    assert f"{s0['mean']:.3f} ± {s0['ci']:.3f}" in md


def test_cfr_split_by_text_kind_recomputes_from_records_and_clip_flags(run):
    """The report's locomotion / in-place split: each part recomputed from the saved per-sample frame counts
    and the world's clips.csv, and the two parts pooled back give the row's frame-pooled CFR."""
    import csv

    from sceneadapt.eval.figures import cfr_by_text_kind

    out, res, world = run["out"], run["results"], run["world"]
    with open(world / "humanml3d" / "clips.csv", newline="") as f:
        moving = {r["id"]: r["locomotion"] == "1" for r in csv.DictReader(f)}
    split = {r["name"]: r for r in cfr_by_text_kind(res, out)}
    rows = [r for r in res["tables"]["scene_t2m"] if r["role"] not in ("shuffled", "shuffled_time")]
    assert set(split) == {r["name"] for r in rows}
    seen_kinds, saw_joints = set(), False
    for row in rows:
        counts = {True: np.zeros(3), False: np.zeros(3)}
        moved: dict[bool, list[float]] = {True: [], False: []}
        for f in row["files"]:
            with np.load(out / f["record"]) as z:
                for i, (t, c, v) in enumerate(zip(z["text_id"], z["colliding_frames"], z["valid_frames"])):
                    counts[moving[str(t)]] += (c, v, 1)
                    if "world_joints" in z.files:  # pelvis (joint 0), horizontal (x, z), first to last valid frame
                        path = z["world_joints"][i, : z["lengths"][i], 0][:, [0, 2]]
                        moved[moving[str(t)]].append(float(np.linalg.norm(path[-1] - path[0])))
        for flag, key in ((True, "locomotion"), (False, "in_place")):
            cfr, n = split[row["name"]][key]
            assert n == counts[flag][2]
            if n:
                seen_kinds.add(key)
                assert cfr == pytest.approx(counts[flag][0] / counts[flag][1], abs=1e-9)
            got = split[row["name"]]["displacement"][key]
            if moved[flag]:
                saw_joints = True
                assert got == pytest.approx(np.mean(moved[flag]), abs=1e-6)
            else:
                assert got is None
        pooled = (counts[True][0] + counts[False][0]) / (counts[True][1] + counts[False][1])
        parts = [(split[row["name"]][k][0] or 0.0) * counts[flag][1] for k, flag in (("locomotion", True), ("in_place", False))]
        assert sum(parts) / (counts[True][1] + counts[False][1]) == pytest.approx(pooled, abs=1e-9)
    assert seen_kinds == {"locomotion", "in_place"}, "the evaluation set should hold both kinds of text"
    assert saw_joints, "the fixture run saves world joints, so displacement should be measured"
    assert "CFR, locomotion texts" in (out / "report.md").read_text()
    assert "displacement, locomotion (m)" in (out / "report.md").read_text()


def test_numbers_recompute_from_the_saved_arrays(run):
    """Independent path: the torchmetrics classes on the saved embeddings and world joints."""
    from sceneadapt.datamodules.trumans_release import TrumansRelease
    from sceneadapt.metrics import FID, Diversity, MMDist, RPrecision
    from sceneadapt.metrics.scene import CollisionFrameRatio, JointCollisionRatio, MeanMaxPenetration, PenetrationStats

    out, res = run["out"], run["results"]
    release = TrumansRelease.open(run["world"] / "trumans")
    pairs = res["protocol"]["diversity_pairs"]
    for row in res["tables"]["scene_t2m"]:
        if row["role"] not in ("stage0", "sceneadapt", "real"):
            continue
        for rep, (f, metrics) in enumerate(zip(row["files"], row["per_replication"])):
            with np.load(out / f["record"]) as z, np.load(out / f["fid_reference"]) as ref:
                t, m = torch.from_numpy(z["text_emb"]), torch.from_numpy(z["motion_emb"])
                rp = RPrecision(top_k=3, seed=rep)
                rp.update(t, m)
                np.testing.assert_allclose(rp.compute().numpy(), [metrics[k] for k in ("rp1", "rp2", "rp3")])
                fid = FID()
                fid.update(torch.from_numpy(ref["motion_emb"]), real=True)
                fid.update(m, real=False)
                assert float(fid.compute()) == pytest.approx(metrics["fid"], rel=1e-6, abs=1e-9)
                mm = MMDist()
                mm.update(t, m)
                assert float(mm.compute()) == pytest.approx(metrics["mmdist"], rel=1e-6)
                div = Diversity(pairs=pairs, seed=rep)
                div.update(m)
                assert float(div.compute()) == pytest.approx(metrics["diversity"], rel=1e-6)
                joints = torch.from_numpy(z["world_joints"])
                lengths = torch.from_numpy(z["lengths"])
                sdfs = [release.sdf(str(name)) for name in z["scene"]]
            valid = torch.arange(joints.shape[1])[None, :] < lengths[:, None]
            scene = {"cfr": CollisionFrameRatio(), "mmp": MeanMaxPenetration(), "jcr": JointCollisionRatio()}
            stats = PenetrationStats()
            for metric in [*scene.values(), stats]:
                metric.update(joints, sdfs, valid)
            for key, metric in scene.items():
                assert float(metric.compute()) == pytest.approx(metrics[key], abs=1e-6), (row["name"], key)
            for key, value in stats.compute().items():
                assert float(value) == pytest.approx(metrics[key], abs=1e-4), (row["name"], key)
    # the interval is 1.96 · std(ddof 0) / √reps of the per-replication values
    for row in res["tables"]["inbetween"]:
        vals = np.array([m["mjpe_all"] for m in row["per_replication"]])
        assert row["metrics"]["mjpe_all"]["ci"] == pytest.approx(1.96 * vals.std() / np.sqrt(len(vals)))


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("change, expect", [
    ("missing_stage0", "not found"),
    ("stage0_is_evaluator", "not a sceneadapt stage"),
    ("evaluator_is_stage0", "expected a ContrastiveEvaluator"),
    ("cakey_is_lora", "needs a Stage 1 cakey adapter file"),
    ("sceneadapt_is_cakey", "needs SceneCo"),
    ("too_few_samples", "num_samples must be a finite number >= 32"),
    ("unknown_key", "unknown key"),
])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(run, tmp_path, capsys, change, expect):
    files = dict(run["files"])
    out = tmp_path / "out"
    extra: dict = {}
    if change == "missing_stage0":
        files["stage0"] = tmp_path / "nope.ckpt"
    elif change == "stage0_is_evaluator":
        files["stage0"] = files["evaluator"]
    elif change == "evaluator_is_stage0":
        files["evaluator"] = files["stage0"]
    elif change == "too_few_samples":
        extra["protocol"] = {"replications": 1, "num_samples": 16}
    elif change == "unknown_key":
        extra["replicatoins"] = 3
    recipe = write_recipe(tmp_path / "r.yaml", run["world"], files, out, run["evalset"], **extra)
    if change in ("cakey_is_lora", "sceneadapt_is_cakey"):
        text = recipe.read_text()
        if change == "cakey_is_lora":
            text = text.replace(f"cakey: {files['cakey']}", f"cakey: {files['lora']}")
        else:
            text = text.replace(f"sceneadapt: {files['stage2']}", f"sceneadapt: {files['cakey']}")
        recipe.write_text(text)
    assert main(["evaluate", "-c", str(recipe), "--quiet"]) == 2
    line = _one_error_line(capsys)
    assert expect in line, line
    assert not out.exists()


def test_missing_recipe_is_one_line(tmp_path, capsys):
    assert main(["evaluate", "-c", str(tmp_path / "none.yaml")]) == 2
    assert "evaluation recipe not found" in _one_error_line(capsys)


def test_rerun_gives_the_same_numbers(run, tmp_path):
    """Same recipe and seed -> the same per-replication metrics (timings aside); --out redirects. The rerun
    leaves out the no-text scene-term rows (``scene.scene_term: false``): every other row is unchanged (each
    row's entries and seeds do not depend on which rows run)."""
    from sceneadapt.eval.evaluate import run as evaluate

    out = tmp_path / "again"
    evaluate(run["recipe"], out=str(out), overrides={"scene.scene_term": False}, log=lambda *_: None)
    again = json.loads((out / "results.json").read_text())
    kept = [r for r in run["results"]["tables"]["scene_t2m"] if not r["role"].startswith("scene_term")]
    assert len(kept) == len(run["results"]["tables"]["scene_t2m"]) - 2 == len(again["tables"]["scene_t2m"])
    for a, b in zip(kept + run["results"]["tables"]["inbetween"],
                    again["tables"]["scene_t2m"] + again["tables"]["inbetween"]):
        assert a["name"] == b["name"]
        for ma, mb in zip(a["per_replication"], b["per_replication"]):
            ma.pop("seconds_per_sample", None)
            mb.pop("seconds_per_sample", None)
            assert ma == pytest.approx(mb, rel=1e-5, abs=1e-7), a["name"]


def test_family_order_ranks_by_the_first_rows_cfr_and_breaks_ties_by_name():
    """The family chart's rows: real motion's (the first row's) highest CFR on top, ties (in-place families at
    0) by name, whatever order the groups arrive in (they came from a set, so the figure changed with the
    string-hash seed). acc rows are (colliding, valid, samples, displacement sum, displaced)."""
    from sceneadapt.eval.figures import family_order

    def acc(pairs):
        return {k: np.array([c, 10.0, 1.0, 0.0, 0.0]) for k, c in pairs}

    real = [("squat", 0.0), ("walk", 4.0), ("bow", 0.0), ("run", 6.0), ("wave", 0.0)]
    for order in (real, real[::-1], real[2:] + real[:2]):
        per_row = {"Real": acc(order), "Stage 0": acc([("kick", 9.0), *order])}
        assert family_order(per_row) == ["run", "walk", "bow", "kick", "squat", "wave"]
