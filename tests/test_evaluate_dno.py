"""Table 1's DNO row in a tiny ``sceneadapt evaluate``: labelled with its iteration count, on its subset of
entries, its seconds per sample measured, its claim in the claims table with the measured numbers; and every
other row's numbers the same with and without it (each row's entries and seeds are its own)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from evaluate_fixtures import build_models, write_recipe

from sceneadapt.eval.evaluate import run as evaluate

pytestmark = pytest.mark.slow  # one tiny training + two small evaluation runs

DNO = {"enabled": True, "num_samples": 32, "iterations": 3, "warm_up": 0, "ddim_steps": 2}


@pytest.fixture(scope="module")
def runs(tiny_world: Path, tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("evaluate_dno")
    files = build_models(tiny_world, root / "models")
    small = dict(w_s=[0.5], scene={"sceneadapt": str(files["stage2"]), "scene_term": False},
                 inbetween={"imputation": False}, scene_inbetween={"enabled": False},
                 protocol={"replications": 2, "num_samples": 40, "seed": 0}, save_joints=False)
    out = {}
    for name, dno in (("with", DNO), ("without", {"enabled": False}), ("first", {**DNO, "replications": 1})):
        recipe = write_recipe(root / f"{name}.yaml", tiny_world, files, root / name, root / "evalset.json", dno=dno, **small)
        evaluate(recipe, log=lambda *_: None)
        out[name] = (root / name, json.loads((root / name / "results.json").read_text()))
    return out


def test_dno_row_is_labelled_timed_and_on_its_subset(runs):
    out, results = runs["with"]
    (row,) = [r for r in results["tables"]["scene_t2m"] if r["role"] == "dno"]
    assert row["name"] == "DNO (3 iterations, 2 DDIM steps, 32 entries)"
    assert row["generate_s"] > 0 and all(m["seconds_per_sample"] > 0 for m in row["per_replication"])
    assert all(m["cfr"] is not None for m in row["per_replication"])
    records = [np.load(out / f["record"]) for f in row["files"]]
    assert [len(rec["entry"]) for rec in records] == [32, 32]
    stage0 = [r for r in results["tables"]["scene_t2m"] if r["role"] == "stage0"][0]
    assert set(records[0]["entry"]) <= set(np.load(out / stage0["files"][0]["record"])["entry"])
    assert not np.array_equal(records[0]["entry"], records[1]["entry"])  # each replication draws its own subset


def test_dno_on_the_first_replications_only(runs):
    """``dno.replications: 1``: the row's one replication is the full run's first, number for number."""
    rows = {k: [r for r in runs[k][1]["tables"]["scene_t2m"] if r["role"] == "dno"][0] for k in ("with", "first")}
    assert len(rows["first"]["per_replication"]) == 1 and len(rows["first"]["files"]) == 1
    a, b = (dict(rows[k]["per_replication"][0]) for k in ("first", "with"))
    a.pop("seconds_per_sample"), b.pop("seconds_per_sample")
    assert a == b
    others = [r for r in runs["first"][1]["tables"]["scene_t2m"] if r["role"] != "dno"]
    assert all(len(r["per_replication"]) == 2 for r in others)


def test_dno_claim_reports_its_numbers(runs):
    _, results = runs["with"]
    (claim,) = [c for c in results["claims"] if c["claim"].startswith("DNO")]
    assert claim["status"] in ("reproduced", "within noise", "not reproduced")
    for measured in ("CFR DNO (3 iterations", "R-P@3 DNO", "s/sample DNO", "ratio"):
        assert measured in claim["evidence"]
    _, without = runs["without"]
    assert not [c for c in without["claims"] if c["claim"].startswith("DNO")]


def test_dno_needs_r_precisions_batch(tmp_path):
    from sceneadapt.eval.dno import DNOSpec

    with pytest.raises(ValueError, match="^dno.num_samples must be >= 32"):
        DNOSpec(num_samples=8)
    with pytest.raises(ValueError, match="^dno.iterations must be"):
        DNOSpec(iterations=0)
    with pytest.raises(ValueError, match="^dno.replications must be >= 1"):
        DNOSpec(replications=0)


def test_other_rows_do_not_change_with_the_dno_row(runs):
    a = [r for r in runs["with"][1]["tables"]["scene_t2m"] if r["role"] != "dno"]
    b = runs["without"][1]["tables"]["scene_t2m"]
    assert [r["name"] for r in a] == [r["name"] for r in b]
    for ra, rb in zip(a, b):
        for ma, mb in zip(ra["per_replication"], rb["per_replication"]):
            ma, mb = dict(ma), dict(mb)
            ma.pop("seconds_per_sample", None)
            mb.pop("seconds_per_sample", None)
            assert ma == mb, ra["name"]


def test_plan_counts_the_dno_subset(runs):
    from sceneadapt.eval.plan import make_plan

    out, _ = runs["with"]
    plan = make_plan(out.parent / "with.yaml", log=lambda s: None)
    (row,) = [r for r in plan.rows if r.name.startswith("DNO")]
    assert (row.samples, row.total) == (32, 64) and row.seconds > 0
    stage0 = [r for r in plan.rows if r.name == "MDM (Stage 0)"][0]
    assert (stage0.samples, stage0.total) == (40, 80)
