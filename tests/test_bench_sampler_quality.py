"""benchmarks/bench_sampler_quality.py: the sampler × steps quality grid runs end to end on
tiny models through the evaluation machinery, and its match criterion does what its docstring says."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from evaluate_fixtures import build_models, write_recipe

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_sampler_quality as Q  # noqa: E402

from sceneadapt.diffusion.sampler_quality import read_quality_table  # noqa: E402
from sceneadapt.precision import cpu_model_name  # noqa: E402


def _row(**metrics) -> dict:
    return {"metrics": {k: {"mean": m, "ci": c} for k, (m, c) in metrics.items()}}


def test_match_criterion():
    ref = _row(fid=(1.0, 0.2), rp3=(0.5, 0.05), cfr=(0.10, 0.02))
    assert Q.matches(_row(fid=(1.15, 0.3), rp3=(0.46, 0.05), cfr=(0.11, 0.02)), ref) is True
    assert Q.matches(_row(fid=(1.3, 0.01), rp3=(0.5, 0.05), cfr=(0.1, 0.0)), ref) is False  # FID outside
    assert Q.matches(_row(fid=(1.0, 0.0), rp3=(0.5, 0.0), cfr=(0.13, 0.0)), ref) is False  # CFR worse
    assert Q.matches(_row(fid=(1.0, 0.0), rp3=(0.5, 0.0), cfr=(0.05, 0.0)), ref) is True  # CFR better is fine
    assert Q.matches(_row(mjpe_key=(0.2, 0.0)), _row(mjpe_key=(0.1, 0.05))) is False
    assert Q.matches(_row(), ref) is None  # nothing comparable


@pytest.mark.slow
def test_grid_runs_on_tiny_models(tiny_world, tmp_path):
    files = build_models(tiny_world, tmp_path / "models")
    recipe = write_recipe(tmp_path / "eval.yaml", tiny_world, files, tmp_path / "unused", tmp_path / "evalset.json",
                          w_s=[0.5], protocol={"replications": 1, "num_samples": 32, "seed": 0},
                          scene={"sceneadapt": str(files["stage2"])},
                          inbetween={"keyframe_stride": 20, "imputation": False, "cakey": str(files["cakey"])})
    assert Q.main(["-c", str(recipe), "--samplers", "ddim", "dpm++2m", "--steps", "2", "--out", str(tmp_path / "q")]) == 0
    table = (tmp_path / "q" / "quality.md").read_text()
    lines = [ln for ln in table.splitlines() if ln.startswith("| ") and "sampler" not in ln]
    assert table.splitlines()[0].startswith(f"Sampler quality on {recipe} ({cpu_model_name()}, ")  # the CPU by name
    names = {ln.split(" | ")[0][2:] for ln in lines}
    assert names == {"MDM (Stage 0)", "SceneAdapt (w_s = 0.5)", "CaKey (ours)"}
    assert len(lines) == 6 and sum("| reference |" in ln for ln in lines) == 3
    assert all(ln.rstrip(" |").endswith(("yes", "no")) for ln in lines if "dpm++2m" in ln)
    assert (tmp_path / "q" / "dpmpp2m_2" / "results.json").is_file()


def test_grid_names_spacings_and_the_table_shows_them(monkeypatch, tmp_path):
    seen = []

    def fake_run(recipe, out, overrides, log):
        seen.append((Path(out).name, overrides["sampling.spacing"]))
        row = {"name": "SceneAdapt (w_s = 0)", "role": "sceneadapt", "generate_s": 1.0, **_row(fid=(0.4, 0.01))}
        return {"tables": {"scene_t2m": [row], "inbetween": []}, "protocol": {"replications": 1, "num_samples": 32}}, {}

    monkeypatch.setattr(Q.evaluate, "run", fake_run)
    runs = Q.run_grid("r.yaml", ["ddim", "dpm++2m"], [10, 50], tmp_path, spacings=["uniform", "quadratic"], log=lambda s: None)
    assert [n for n, _ in seen] == ["ddim_10", "ddim_50", "ddim_quadratic_10", "dpmpp2m_10", "dpmpp2m_50",
                                    "dpmpp2m_quadratic_10"]  # no spacing variant at the full step count
    table = Q.quality_table(Q.quality_rows(runs))
    assert "| SceneAdapt (w_s = 0) | ddim | uniform | 50 |" in table and "| reference |" in table
    assert "| SceneAdapt (w_s = 0) | dpm++2m | quadratic | 10 |" in table


def test_the_written_table_is_what_the_package_reads_and_round_trips_through_markdown(tmp_path):
    ref, fast, slow = (_row(fid=(0.40, 0.05), rp3=(0.70, 0.05), cfr=(0.20, 0.05)), _row(fid=(0.42, 0.05), rp3=(0.71, 0.05), cfr=(0.21, 0.05)),
                       _row(fid=(0.60, 0.05), rp3=(0.70, 0.05), cfr=(0.20, 0.05)))
    rows = [{"method": "S0", "sampler": s, "spacing": sp, "steps": n, "s_per_sample": 1.0, **r}
            for s, sp, n, r in (("ddim", "uniform", 50, ref), ("dpm++2m", "karras", 8, fast), ("dpm++2m", "uniform", 6, slow))]
    markdown = Q.quality_table(rows)
    assert Q.rows_from_markdown("intro\n\n" + markdown + "\n\nafter") == rows
    path = tmp_path / "t.json"
    path.write_text(json.dumps(Q.table_json(rows, {"command": "test"})))
    assert str(read_quality_table(path).choice()) == "dpm++2m, 8 karras steps"  # 6 uniform steps miss on FID


def test_the_packaged_table_holds_the_rows_of_results_md():
    """The package's table is the benchmark's reading of the RESULTS.md table it cites (to the printed digits)."""
    def rounded(rows):
        return [(r["method"], r["sampler"], r["spacing"], r["steps"],
                 {k: (round(v["mean"], 3), round(v["ci"], 3)) for k, v in r["metrics"].items()}) for r in rows]
    results = (Path(__file__).resolve().parents[1] / "benchmarks" / "RESULTS.md").read_text()
    assert sorted(rounded(read_quality_table().rows), key=str) == sorted(rounded(Q.rows_from_markdown(results)), key=str)
