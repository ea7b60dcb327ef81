"""``sceneadapt evaluate --plan``: the sample counts of every row, an estimate that adds up, and a plan for a
recipe whose model files are absent (untrained stand-ins, sampling only)."""

from __future__ import annotations

from pathlib import Path

import pytest

from sceneadapt.commands import main

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def tiny(tiny_world: Path, tmp_path_factory) -> dict:
    from evaluate_fixtures import build_models, write_recipe

    root = tmp_path_factory.mktemp("plan")
    files = build_models(tiny_world, root / "models")
    recipe = write_recipe(root / "eval.yaml", tiny_world, files, root / "report", root / "evalset.json",
                          sampling={"steps": 2, "w_t": 2.5, "batch_size": 16}, protocol={"replications": 3, "num_samples": 32})
    return {"root": root, "recipe": recipe, "files": files, "world": tiny_world}


def test_plan_counts_every_row_and_its_estimate_adds_up(tiny, capsys):
    from sceneadapt.eval.plan import make_plan

    plan = make_plan(tiny["recipe"], log=lambda s: None)
    names = [r.name for r in plan.rows]
    assert "MDM (Stage 0)" in names and "CaKey (ours)" in names and any(n.startswith("Table 4") for n in names)
    for r in plan.rows:
        if not r.name.startswith(("Table 4", "probes")):
            assert (r.samples, r.total) == (32, 96), r
        assert r.seconds >= 0
    assert sum(r.seconds for r in plan.rows) == pytest.approx(sum(plan.seconds.values()))
    f = plan.fixed
    once = f["start-up"] + f["loading"] + f["scene grids"] + f["warm-up"] + f["metrics"] + f["report"]
    assert plan.total(1) == pytest.approx(sum(plan.seconds.values()) + once)
    assert all(plan.total(n) >= plan.total(2 * n) - 1e-9 for n in (2, 4))  # more devices never cost more
    assert f["loading"] > 0 and f["report"] > 0 and f["start-up"] > 0
    assert main(["evaluate", "-c", str(tiny["recipe"]), "--plan", "--quiet", "--out", str(tiny["root"] / "o")]) == 0
    text = capsys.readouterr().out
    assert "samples/rep" in text and "estimated time here, one process:" in text and "on N devices" in text
    assert not (tiny["root"] / "o").exists()  # a plan runs nothing


def test_plan_of_absent_models_uses_stand_ins(tiny, tmp_path, capsys):
    """Absent files (the paper recipe's placeholders): the rows are still counted, sampling is timed on stand-ins."""
    from evaluate_fixtures import write_recipe

    files = dict(tiny["files"])
    for k in ("stage2", "cakey", "lora"):
        files[k] = tmp_path / f"absent_{k}.safetensors"
    recipe = write_recipe(tmp_path / "r.yaml", tiny["world"], files, tmp_path / "out", tiny["root"] / "evalset.json",
                          sampling={"steps": 2, "w_t": 2.5, "batch_size": 16}, protocol={"replications": 2, "num_samples": 40})
    assert main(["evaluate", "-c", str(recipe), "--plan", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "stand-ins" in text and "scene.sceneadapt" in text and "sampling alone is timed" in text
    assert "SceneAdapt (w_s = 1)" in text and "MDM + LoRA" in text
    row = next(line for line in text.splitlines() if line.startswith("SceneAdapt (w_s = 1)"))
    assert row.split()[4:6] == ["40", "80"], row


def _baseline_recipe(tiny, folder: Path) -> Path:
    """The tiny recipe with the paper's baseline rows absent (CondMDI, the two triplet rows; DNO needs no file) and
    SceneAdapt's file too (a required file: the stand-in plan, the paper recipe's)."""
    from evaluate_fixtures import write_recipe

    files = dict(tiny["files"])
    scene = {"sceneadapt": str(folder / "absent_stage2.safetensors"), "scene_term": False, "extra": [
        {"name": "MDM + ControlNet (triplets)", "adapters": str(folder / "absent_controlnet.safetensors"),
         "role": "triplet_controlnet", "optional": True},
        {"name": "MDM + SceneCo (triplets)", "adapters": str(folder / "absent_sceneco.safetensors"),
         "role": "triplet_sceneco", "optional": True}]}
    inbetween = {"keyframe_stride": 20, "cakey": str(files["cakey"]),
                 "condmdi": {"path": str(folder / "absent_condmdi.ckpt"), "optional": True}}
    return write_recipe(folder / "baselines.yaml", tiny["world"], files, folder / "out", tiny["root"] / "evalset.json",
                        w_s=[0.5], scene=scene, inbetween=inbetween, scene_inbetween={"enabled": False},
                        dno={"enabled": True, "num_samples": 32, "iterations": 4, "warm_up": 0, "ddim_steps": 2},
                        sampling={"steps": 2, "w_t": 2.5, "batch_size": 16}, protocol={"replications": 2, "num_samples": 40})


def test_absent_baselines_get_stand_ins_of_their_kind(tiny, tmp_path):
    """A triplet ControlNet row is stood in by a ControlNet file, a triplet SceneCo row by a SceneCo file trained
    with captions, CondMDI by a CondMDI checkpoint on the recipe's Stage 0."""
    from sceneadapt.adapters import read_adapter_config
    from sceneadapt.eval.stand_ins import stand_in_recipe
    from sceneadapt.eval.recipe import load_recipe
    from sceneadapt.stages import CondMDI, load_stage

    notes: list[str] = []
    recipe = stand_in_recipe(load_recipe(_baseline_recipe(tiny, tmp_path)), tmp_path, notes)
    controlnet, sceneco = (read_adapter_config(x.adapters) for x in recipe.scene.extra)
    assert controlnet["kinds"] == ["controlnet"] and controlnet["training"]["scene_text"]
    assert sceneco["kinds"] == ["sceneco"] and sceneco["training"]["scene_text"]
    assert not any(x.optional for x in recipe.scene.extra)  # counted, not left out
    assert recipe.stage0 == str(tiny["files"]["stage0"])  # present: the stand-ins are built on it
    assert isinstance(load_stage(recipe.inbetween.condmdi.path), CondMDI)
    assert recipe.inbetween.cakey == str(tiny["files"]["cakey"])  # present files stay
    assert "inbetween.condmdi" in notes[0] and "'MDM + ControlNet (triplets)' (triplet_controlnet)" in notes[0]


def test_plan_of_absent_baselines_times_every_row(tiny, tmp_path):
    from sceneadapt.eval.plan import make_plan

    plan = make_plan(_baseline_recipe(tiny, tmp_path), log=lambda s: None)
    rows = {r.name: r for r in plan.rows}
    for name in ("CondMDI", "MDM + ControlNet (triplets)", "MDM + SceneCo (triplets)",
                 "DNO (4 iterations, 2 DDIM steps, 32 entries)"):
        assert rows[name].seconds > 0, name
    assert (rows["CondMDI"].samples, rows["CondMDI"].total) == (40, 80)
    assert rows["DNO (4 iterations, 2 DDIM steps, 32 entries)"].total == 64
    assert all(r.seconds > 0 for r in plan.rows)
    note = next(n for n in plan.notes if "stand-ins" in n)
    assert all(k in note for k in ("inbetween.condmdi", "MDM + ControlNet (triplets)", "MDM + SceneCo (triplets)"))
    assert any(n.startswith("DNO timed at 1 iteration(s)") for n in plan.notes)
