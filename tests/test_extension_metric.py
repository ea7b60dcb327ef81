"""A metric added through the registry alone (:mod:`sceneadapt.eval.registry`) reaches the per-sample records,
``results.json`` and the report of a tiny evaluation: the mean pelvis height over each clip's valid frames."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from evaluate_fixtures import build_models, write_recipe

from sceneadapt.eval import registry
from sceneadapt.eval.registry import Clips, metric, table_columns

pytestmark = pytest.mark.slow  # one tiny training + one small evaluation run

KEY, LABEL = "pelvis_height", "pelvis height (m)"


def pelvis_height(clips: Clips) -> dict[str, np.ndarray]:
    """``(B,)``: each clip's mean pelvis (joint 0) height, Y up, over its valid frames (m)."""
    y = clips.joints[:, :, 0, 1].double()
    return {KEY: ((y * clips.valid).sum(1) / clips.lengths).numpy()}


@pytest.fixture(scope="module")
def registered():
    metric(KEY, LABEL, needs=(KEY,), tables=("scene_t2m", "inbetween"), per_sample=pelvis_height)(
        lambda rec, ctx: rec[KEY].mean())
    yield
    registry.unregister_metric(KEY)


@pytest.fixture(scope="module")
def run(registered, tiny_world: Path, tmp_path_factory) -> dict:
    from sceneadapt.eval.evaluate import run as evaluate

    root = tmp_path_factory.mktemp("extension")
    files = build_models(tiny_world, root / "models")
    out = root / "report"
    # Stage 0 and its imputation row only: the rows of both tables the metric names, and real motion
    recipe = write_recipe(root / "eval.yaml", tiny_world, files, out, root / "evalset.json", scene={},
                          inbetween={"keyframe_stride": 20}, scene_inbetween={"enabled": False})
    evaluate(recipe, log=lambda *_: None)
    return {"out": out, "results": json.loads((out / "results.json").read_text())}


def test_the_column_sits_in_its_tables_before_the_cost_column(registered):
    scene, inbetween = (table_columns(t) for t in ("scene_t2m", "inbetween"))
    assert scene[-2:] == ((KEY, LABEL), ("seconds_per_sample", "s/sample ↓"))
    assert inbetween[-2] == (KEY, LABEL) and KEY not in dict(table_columns("scene_inbetween"))
    with pytest.raises(ValueError, match="registered already"):
        metric(KEY, LABEL, needs=(KEY,))(lambda rec, ctx: 0.0)
    with pytest.raises(ValueError, match="unknown tables"):
        metric("other", "other", needs=(KEY,), tables=("table9",))(lambda rec, ctx: 0.0)


def test_the_metric_reaches_results_json_and_the_report(run):
    out, tables = run["out"], run["results"]["tables"]
    by_role = {r["role"]: r for t in ("scene_t2m", "inbetween") for r in tables[t]}
    assert {"real", "stage0", "gt", "imputation"} <= set(by_role)
    for role in ("real", "stage0", "gt", "imputation"):
        row = by_role[role]
        summary = row["metrics"][KEY]
        assert len(summary["values"]) == 2 and summary["mean"] == pytest.approx(np.mean(summary["values"]))
        for f, per_rep in zip(row["files"], row["per_replication"]):
            with np.load(out / f["record"]) as z:
                heights = z[KEY]
                assert heights.shape == z["lengths"].shape  # one value per clip
                assert per_rep[KEY] == pytest.approx(float(heights.mean()))
                if "world_joints" in z.files:  # the scene rows save their world joints: recompute from them
                    joints, lengths = torch.from_numpy(z["world_joints"]), z["lengths"]
                    again = [float(joints[i, :n, 0, 1].double().mean()) for i, n in enumerate(lengths)]
                    np.testing.assert_allclose(heights, again, rtol=1e-6)
    assert by_role["real"]["metrics"][KEY]["mean"] > 0.3  # a standing body's pelvis, not the floor
    assert KEY not in by_role["shuffled"]["metrics"]  # rows of embeddings alone have no motion to measure
    report = (out / "report.md").read_text()
    assert report.count(LABEL) == 2  # a column of Table 1 and of Table 3
