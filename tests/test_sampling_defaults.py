"""Sampling defaults from the sampler quality table: the packaged table's choice is every entry point's default
(``SamplingOptions``, ``generate``, the pipeline, the evaluation recipe), a hand-made table moves them all, the
paper's sampling is one flag away, and bad step counts or tables are one line with exit 2 and nothing written."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from tiny_stage_files import TINY, write_stage0

from sceneadapt import SceneAdaptPipeline
from sceneadapt.commands import main
from sceneadapt.diffusion import DiffusionConfig, SamplingOptions
from sceneadapt.diffusion import sampler_quality as Q
from sceneadapt.errors import InputError
from sceneadapt.eval.recipe import SamplingSpec
from sceneadapt.stages import TextToMotion
from sceneadapt.stages.checkpoint import write_checkpoint


def _row(method: str, sampler: str, spacing: str, steps: int, fid: float, rp3: float = 0.7, cfr: float = 0.2,
         ci: float = 0.05) -> dict:
    return {"method": method, "sampler": sampler, "spacing": spacing, "steps": steps,
            "metrics": {"fid": {"mean": fid, "ci": ci}, "rp3": {"mean": rp3, "ci": ci}, "cfr": {"mean": cfr, "ci": ci}}}


def _table(path: Path, rows: list[dict], **extra) -> Path:
    path.write_text(json.dumps({"format": Q.TABLE_FORMAT, "version": 1,
                                "reference": {"sampler": "ddim", "spacing": "uniform", "steps": 50}, "rows": rows, **extra}))
    return path


def hand_table(path: Path) -> Path:
    """DDIM 8 quadratic matches DDIM 50 on both rows; DPM++(2M) 6 karras misses on one (its R-P@3)."""
    rows = []
    for method in ("MDM (Stage 0)", "SceneAdapt (w_s = 1)"):
        rows += [_row(method, "ddim", "uniform", 50, 0.40), _row(method, "ddim", "quadratic", 8, 0.42),
                 _row(method, "dpm++2m", "karras", 6, 0.41, rp3=0.7 if method.startswith("MDM") else 0.6)]
    return _table(path, rows)


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("defaults")
    long = write_checkpoint(TextToMotion(**{**TINY, "diffusion": DiffusionConfig(steps=50)}), root / "stage0_t50.ckpt")
    return {"t20": write_stage0(root / "stage0.ckpt"), "t50": long}


def _generate(ckpt: Path, out: Path, *extra: str) -> dict:
    assert main(["generate", "--ckpt", str(ckpt), "--text", "a person walks", "--seconds", "0.5", "--video", "none",
                 "--out", str(out), *extra]) == 0
    return json.loads((out / "samples.json").read_text())["args"]


def test_the_packaged_table_picks_the_fewest_steps_matching_ddim_50_and_every_entry_point_defaults_to_it():
    table = Q.read_quality_table()
    choice = table.choice()
    assert Q.default_sampling() == choice and table.reference == Q.PAPER_SAMPLING
    ref = {r["method"]: r for r in table.rows if Q._setting(r) == table.reference}
    chosen = [r for r in table.rows if Q._setting(r) == choice]
    assert chosen and all(Q.row_matches(r, ref[r["method"]]) for r in chosen)  # the rule, row by row
    assert not any(table.matches(s) for s in table.settings() if s.steps < choice.steps)  # none fewer matches
    o, spec = SamplingOptions(), SamplingSpec()
    assert (o.sampler, o.spacing, o.steps) == (spec.sampler, spec.spacing, spec.steps) == (choice.sampler, choice.spacing, choice.steps)
    assert Q.resolve_sampling() == choice


def test_the_rule_reads_every_row_and_breaks_ties_by_fid(tmp_path):
    table = Q.read_quality_table(hand_table(tmp_path / "t.json"))
    assert not table.matches(Q.SamplingChoice("dpm++2m", "karras", 6))  # misses on the scene row
    assert table.choice() == Q.SamplingChoice("ddim", "quadratic", 8)
    with pytest.raises(InputError, match=r"none of its dpm\+\+2m settings matches ddim, 50 uniform steps"):
        table.choice("dpm++2m")
    rows = [_row("S0", "ddim", "uniform", 50, 0.40), _row("S0", "ddim", "karras", 8, 0.43), _row("S0", "ddim", "logsnr", 8, 0.38)]
    assert Q.read_quality_table(_table(tmp_path / "tie.json", rows)).choice() == Q.SamplingChoice("ddim", "logsnr", 8)
    rows = [_row("S0", "ddim", "uniform", 50, 0.40), _row("S0", "dpm++2m", "karras", 5, 0.60)]  # FID outside: none matches
    assert Q.read_quality_table(_table(tmp_path / "none.json", rows)).choice() == Q.PAPER_SAMPLING


def test_a_hand_made_table_moves_the_defaults_of_generate_the_pipeline_and_sampling_options(models, tmp_path, monkeypatch):
    table = hand_table(tmp_path / "hand.json")
    args = _generate(models["t20"], tmp_path / "a", "--quality-table", str(table))
    assert (args["sampler"], args["spacing"], args["steps"]) == ("ddim", "quadratic", 8)  # recorded as resolved
    args = _generate(models["t20"], tmp_path / "b", "--quality-table", str(table), "--sampler", "dpm++2m", "--steps", "4")
    assert (args["sampler"], args["spacing"], args["steps"]) == ("dpm++2m", "quadratic", 4)  # the others: the table's
    pipe = SceneAdaptPipeline.from_checkpoints(models["t20"])
    moved = pipe("a person walks", seconds=0.5, seed=1, quality_table=table)
    np.testing.assert_array_equal(moved.joints, pipe("a person walks", seconds=0.5, seed=1, steps=8, sampler="ddim",
                                                     spacing="quadratic").joints)
    assert not np.array_equal(moved.joints, pipe("a person walks", seconds=0.5, seed=1).joints)  # the packaged choice differs
    monkeypatch.setattr(Q, "PACKAGED_TABLE", table)  # the packaged table replaced: every default follows
    o = SamplingOptions()
    assert (o.sampler, o.spacing, o.steps) == ("ddim", "quadratic", 8) and SamplingSpec().steps == 8
    args = _generate(models["t20"], tmp_path / "c")
    assert (args["sampler"], args["spacing"], args["steps"]) == ("ddim", "quadratic", 8)


def test_the_default_run_records_the_tables_setting(models, tmp_path):
    args = _generate(models["t20"], tmp_path / "o")
    choice = Q.default_sampling()
    assert (args["sampler"], args["spacing"], args["steps"]) == (choice.sampler, choice.spacing, choice.steps)


def test_the_paper_flag_is_ddim_50_uniform_guided_at_every_step(models, tmp_path):
    assert Q.resolve_sampling(paper=True) == Q.PAPER_SAMPLING == Q.SamplingChoice("ddim", "uniform", 50)
    args = _generate(models["t50"], tmp_path / "p", "--paper-sampling")
    assert (args["sampler"], args["spacing"], args["steps"], args["guidance_interval"]) == ("ddim", "uniform", 50, None)
    pipe = SceneAdaptPipeline.from_checkpoints(models["t50"])
    paper = pipe("a person walks", seconds=0.5, seed=2, sampling="paper")
    explicit = pipe("a person walks", seconds=0.5, seed=2, steps=50, sampler="ddim", spacing="uniform", guidance_interval=None)
    np.testing.assert_array_equal(paper.joints, explicit.joints)


def _bad_tables(root: Path) -> dict[str, Path]:
    (root / "not_json.json").write_text("{rows: [")
    (root / "wrong_format.json").write_text(json.dumps({"format": "something else", "version": 1}))
    out = {k: root / f"{k}.json" for k in ("not_json", "wrong_format")}
    out["no_metrics"] = _table(root / "no_metrics.json", [{"method": "S0", "sampler": "ddim", "spacing": "uniform", "steps": 50}])
    out["bad_sampler"] = _table(root / "bad_sampler.json", [_row("S0", "ddim", "uniform", 50, 0.4), _row("S0", "euler", "uniform", 8, 0.4)])
    out["no_reference"] = _table(root / "no_reference.json", [_row("S0", "ddim", "quadratic", 8, 0.4)])
    out["nan_metric"] = _table(root / "nan_metric.json", [_row("S0", "ddim", "uniform", 50, float("nan"))])
    out["missing"] = root / "absent.json"
    return out


BAD = [  # (extra generate arguments, the option or file the line names, what it says)
    (["--steps", "0"], "--steps", "at least 1"),
    (["--steps", "-3"], "--steps", "at least 1"),
    (["--steps", "21"], "--steps", "T = 20"),
    (["--sampler", "ddim", "--steps", "500"], "--steps", "T = 20"),
    (["--steps", "ten"], "--steps", "whole number of steps or auto"),
    (["--sampler", "dpm++2m", "--steps", "1"], "--steps", "dpm++2m at 1 step is DDIM's first-order update"),
    (["--steps", "2"], "--steps", "dpm++2m at 2 steps is DDIM's first-order update"),  # the table's sampler
    (["--paper-sampling"], "--paper-sampling", "T = 20"),
    (["--paper-sampling", "--steps", "10"], "--paper-sampling", "not both"),
    (["--paper-sampling", "--sampler", "dpm++2m"], "--paper-sampling", "not both"),
    (["--paper-sampling", "--guidance-interval", "0", "100"], "--paper-sampling", "not both"),
    (["--sampler", "ddpm"], "sampler_quality.json", "no ddpm row for --steps auto"),
    (["--sampler", "dpm++2m", "--spacing", "quadratic"], "sampler_quality.json", "no dpm++2m quadratic row"),
]


@pytest.mark.parametrize("extra, names, says", BAD, ids=[" ".join(b[0]) for b in BAD])
def test_bad_step_counts_and_uncovered_settings_are_one_line_and_exit_2(models, tmp_path, capsys, extra, names, says):
    _assert_refused(models["t20"], tmp_path, capsys, extra, names, says)


@pytest.mark.parametrize("kind", ["not_json", "wrong_format", "no_metrics", "bad_sampler", "no_reference", "nan_metric",
                                  "missing"])
def test_a_malformed_quality_table_is_one_line_naming_it(models, tmp_path, capsys, kind):
    path = _bad_tables(tmp_path)[kind]
    _assert_refused(models["t20"], tmp_path, capsys, ["--quality-table", str(path)], str(path),
                    "not found" if kind == "missing" else "not a sampler quality table")
    with pytest.raises(InputError, match=str(path)):
        SceneAdaptPipeline.from_checkpoints(models["t20"])("a person walks", seconds=0.5, quality_table=path)


def _assert_refused(ckpt: Path, tmp_path: Path, capsys, extra: list[str], names: str, says: str) -> None:
    out = tmp_path / "out"
    capsys.readouterr()
    assert main(["generate", "--ckpt", str(ckpt), "--text", "a person walks", "--seconds", "0.5", "--video", "none",
                 "--out", str(out), *extra]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and names in lines[0] and says in lines[0], lines
    assert "Traceback" not in captured.err and captured.out == "" and not out.exists()


def test_the_pipeline_names_its_arguments(models):
    pipe = SceneAdaptPipeline.from_checkpoints(models["t20"])
    for kwargs, msg in ((dict(steps=0), r"^steps: must be at least 1"), (dict(steps=21), r"^steps: 21 steps .*T = 20"),
                        (dict(sampling="fast"), r"^sampling: must be 'auto' or 'paper'"),
                        (dict(steps=1, sampler="dpm++2m"), r"^steps: dpm\+\+2m at 1 step is DDIM's"),
                        (dict(sampling="paper"), r"^sampling: 50 steps .*T = 20"),
                        (dict(sampling="paper", sampler="ddim"), r"^sampling: .*not both"),
                        (dict(sampler="ddpm"), r"sampler_quality.json: has no ddpm row for steps auto")):
        with pytest.raises(InputError, match=msg):
            pipe("a person walks", seconds=0.5, **kwargs)
