"""Text–scene–motion triplets from the embedded world and the two Table 1 baselines trained on them: template
captions of the placed actions, the scene batches that carry them, a tiny ``sceneadapt fit`` of each baseline
recipe (MDM + ControlNet, MDM + SceneCo on triplets), their adapter files rebuilt and sampled, and the one-line
refusal of a world that does not record its actions."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from test_extension_backbone import EXTENT, evaluate, fit
from tiny_stage_files import finite, write_room, write_stage0, write_stage2

from sceneadapt.commands import main
from sceneadapt.datamodules.trumans import TrumansDataModule
from sceneadapt.datamodules.triplets import ACTIONS_FILE, read_placed_actions, window_caption
from sceneadapt.diffusion.samplers import SamplingOptions
from sceneadapt.errors import InputError
from sceneadapt.stages import Conditions, SceneAware

RECIPES = Path(__file__).resolve().parents[1] / "recipes" / "demo"
TINY_DATA = {"text_encoder": "hash:16", "max_frames": 64, "clip_frames": 64, "clip_stride": 64, "grid_extent": EXTENT,
             "scene_batch_size": 2, "prior_batch_size": 2, "mirror_prob": 0.0}


def test_window_captions_name_the_events_inside_the_window():
    events = [("walk", 0, 60, "table"), ("action", 70, 100, "wave"), ("walk", 120, 200, "")]
    assert window_caption(events, 0, 110) == "a person walks to the table and waves"
    assert window_caption(events, 0, 210) == "a person walks to the table, waves, then walks across the room"
    assert window_caption(events, 65, 110) == "a person waves"
    assert window_caption(events, 0, 40) == "a person walks towards the table"  # the walk ends past the window
    assert window_caption(events, 100, 118) == "a person stands still"


def test_the_world_records_its_placed_actions_and_the_scene_clips_carry_their_captions(tiny_world):
    placed = read_placed_actions(tiny_world / "trumans")
    assert placed and all(e[0] in ("walk", "action") and e[1] < e[2] for events in placed.values() for e in events)
    assert any(e[0] == "action" for events in placed.values() for e in events)
    dm = TrumansDataModule(str(tiny_world / "trumans"), text_dim=16, clip_frames=64, max_frames=64, captions="actions",
                           text_encoder="hash:16", split_by="sequence", val_fraction=0.0, test_fraction=0.0)
    clips = dm.dataset("train")
    samples = [clips[i] for i in range(len(clips))]
    assert samples and all(s["text"].startswith("a person ") for s in samples)
    assert all(s["text_emb"].shape == (16,) and s["text_emb"].abs().sum() > 0 for s in samples)
    again = TrumansDataModule(str(tiny_world / "trumans"), text_dim=16, clip_frames=64, max_frames=64, captions="actions",
                              text_encoder="hash:16", split_by="sequence", val_fraction=0.0, test_fraction=0.0)
    assert [again.dataset("train")[i]["text"] for i in range(len(clips))] == [s["text"] for s in samples]
    plain = TrumansDataModule(str(tiny_world / "trumans"), text_dim=16, clip_frames=64, max_frames=64,
                              split_by="sequence", val_fraction=0.0, test_fraction=0.0).dataset("train")[0]
    assert plain["text"] == "" and plain["text_emb"].abs().sum() == 0  # the default: TRUMANS's pairs


@pytest.fixture(scope="module")
def world_without_actions(tiny_world: Path, tmp_path_factory) -> Path:
    """The tiny world as one written before the generator recorded its actions (hard links, no actions.json)."""
    root = tmp_path_factory.mktemp("old_world") / "world"
    shutil.copytree(tiny_world, root, copy_function=os.link, ignore=shutil.ignore_patterns(ACTIONS_FILE, ".*"))
    return root


def test_triplet_captions_of_a_world_without_placed_actions_are_refused_naming_the_file(world_without_actions):
    with pytest.raises(InputError) as err:
        read_placed_actions(world_without_actions / "trumans")
    assert str(err.value).startswith(str(world_without_actions / "trumans" / ACTIONS_FILE))
    bad = world_without_actions.parent / "bad_actions"
    bad.mkdir(exist_ok=True)
    (bad / ACTIONS_FILE).write_text(json.dumps({"sequences": {"room_000_seq000": [["walk", 0]]}}))
    with pytest.raises(InputError, match="not a placed-actions file"):
        read_placed_actions(bad)


def recipe_parts(name: str, stage0: Path, world: Path) -> tuple[dict, dict]:
    """The model and data sections of ``recipes/demo/<name>.yaml`` at tiny size."""
    recipe = yaml.safe_load((RECIPES / f"{name}.yaml").read_text())
    model, data = recipe["model"], recipe["data"]
    model["init_args"].update(base_ckpt=str(stage0), grid_extent=EXTENT,
                              vit={"width": 32, "depth": 1, "heads": 2, "patch_size": 6, "grid_size": 24})
    for kind in ("controlnet", "sceneco"):
        if kind in model["init_args"]:
            model["init_args"][kind]["heads"] = 2
    model["init_args"]["sampling"]["steps"] = 2
    data["init_args"].update(root=str(world), **TINY_DATA)
    return model, data


@pytest.fixture(scope="module")
def runs(tiny_world: Path, tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("triplets")
    s0 = write_stage0(tmp / "stage0.ckpt")
    out = {"stage0": s0}
    for name in ("baseline_controlnet", "baseline_sceneco_triplets"):
        out[name] = fit(tmp / name, *recipe_parts(name, s0, tiny_world)) / "adapters-last.safetensors"
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name, kind", [("baseline_controlnet", "controlnet"), ("baseline_sceneco_triplets", "sceneco")])
def test_each_baseline_recipe_trains_on_triplets_and_its_file_samples_text_and_scene(runs, name, kind):
    config = json.loads(runs[name].with_name("adapters-last.adapter_config.json").read_text())
    assert config["kinds"] == [kind] and config["training"]["scene_text"] is True
    model = SceneAware.from_adapter_file(runs["stage0"], runs[name])
    assert model.scene_text and model.adapter_kind == kind and not model.has_cakey
    torch.manual_seed(0)
    grid = (torch.rand(2, 1, 24, 24, 24) > 0.8).float()
    conditions = Conditions(text_emb=torch.randn(2, 16), scene=grid)
    denoising = model.denoiser(conditions, [20, 16], SamplingOptions())
    assert denoising.denoiser.guidance.terms == ("null", "text")  # D(∅,S), D(T,S)
    with torch.no_grad():
        x = model.sample(conditions, [20, 16], SamplingOptions(steps=2))
    assert x.shape == (2, 20, 263) and torch.isfinite(x).all()


@pytest.mark.slow
def test_generate_samples_a_controlnet_file_in_a_room(runs, tmp_path):
    room = write_room(tmp_path / "room.glb")
    assert main(["generate", "--ckpt", str(runs["stage0"]), "--adapters", str(runs["baseline_controlnet"]), "--scene", str(room),
                 "--text", "a person walks to the table", "--seconds", "2", "--steps", "2", "--sampler", "ddim", "--video", "none",
                 "--out", str(tmp_path / "g")]) == 0
    assert finite(np.load(tmp_path / "g" / "sample00_joints.npy"))


@pytest.mark.slow
def test_fit_of_a_triplet_recipe_on_a_world_without_actions_exits_2_naming_the_file(runs, world_without_actions, tmp_path, capsys):
    model, data = recipe_parts("baseline_controlnet", runs["stage0"], world_without_actions)
    recipe = {"model": model, "data": data, "trainer": {"max_steps": 1, "default_root_dir": str(tmp_path / "run"),
                                                        "enable_progress_bar": False, "accelerator": "cpu", "devices": 1}}
    path = tmp_path / "recipe.yaml"
    path.write_text(yaml.safe_dump(recipe))
    shutil.rmtree(tmp_path / "run", ignore_errors=True)
    assert main(["fit", "-c", str(path)]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert any(str(world_without_actions / "trumans" / ACTIONS_FILE) in line for line in lines), lines
    assert "Traceback" not in "\n".join(lines)


@pytest.mark.slow
def test_evaluate_reports_the_triplet_rows_and_their_claims(runs, tiny_world, tmp_path):
    stage2 = write_stage2(runs["stage0"], tmp_path / "stage2.safetensors")
    extra = [{"name": "MDM + ControlNet (triplets)", "adapters": str(runs["baseline_controlnet"])},  # role from the file
             {"name": "MDM + SceneCo (triplets)", "adapters": str(runs["baseline_sceneco_triplets"]),
              "role": "triplet_sceneco"}]
    rows = evaluate(tiny_world, tmp_path, runs["stage0"], stage2, {"imputation": False}, {"extra": extra})
    for role, name in (("triplet_controlnet", "MDM + ControlNet (triplets)"), ("triplet_sceneco", "MDM + SceneCo (triplets)")):
        assert rows[role]["name"] == name and rows[role]["w_s"] is None
        assert all(np.isfinite(rows[role]["metrics"][k]["mean"]) for k in ("rp3", "cfr"))
    claims = [c for c in rows["claims"] if "trained on text–scene–motion triplets" in c["claim"]]
    assert [c["claim"].split(" trained")[0] for c in claims] == ["MDM + ControlNet", "MDM + SceneCo"]
    assert all(c["status"] in ("reproduced", "within noise", "not reproduced") and "R-P@3" in c["evidence"] for c in claims)


def _row(role: str, w_s, rp3: float, cfr: float, ci: float = 0.01) -> dict:
    metrics = {k: {"mean": v, "ci": ci} for k, v in (("rp3", rp3), ("cfr", cfr), ("fid", 1.0))}
    return {"name": f"{role} {w_s}", "role": role, "w_s": w_s, "metrics": metrics}


def test_the_triplet_claim_compares_with_sceneadapt_at_matched_or_lower_cfr():
    from sceneadapt.eval.claims import check_claims

    sweep = [_row("sceneadapt", 0.0, 0.80, 0.30), _row("sceneadapt", 1.0, 0.60, 0.14), _row("sceneadapt", 2.0, 0.40, 0.07)]
    beaten = _row("triplet_controlnet", None, 0.35, 0.14)  # SceneAdapt at w_s = 1: same CFR, higher R-P@3
    unmatched = _row("triplet_sceneco", None, 0.09, 0.02)  # collides less than any SceneAdapt row
    claims = {c["claim"].split(" trained")[0]: c for c in check_claims([*sweep, beaten, unmatched], [])
              if "trained on text–scene–motion triplets" in c["claim"]}
    assert claims["MDM + ControlNet"]["status"] == "reproduced" and "(w_s = 1)" in claims["MDM + ControlNet"]["claim"]
    assert "R-P@3 triplet_controlnet None 0.350 ± 0.010 vs sceneadapt 1.0 0.600" in claims["MDM + ControlNet"]["evidence"]
    assert claims["MDM + SceneCo"]["status"] == "not reproduced" and "(w_s = 2)" in claims["MDM + SceneCo"]["claim"]
    assert not [c for c in check_claims(sweep, []) if "triplets" in c["claim"]]  # no triplet rows: no claim


def test_an_extra_rows_unknown_role_is_one_line_naming_the_recipe(tmp_path):
    from sceneadapt.eval.recipe import load_recipe

    recipe = yaml.safe_load((RECIPES.parent / "eval" / "demo.yaml").read_text())
    rows = {m.name: m.role for m in load_recipe(RECIPES.parent / "eval" / "demo.yaml").scene_methods()}
    assert rows["MDM + ControlNet (triplets)"] == "triplet_controlnet" and rows["MDM + SceneCo (triplets)"] == "triplet_sceneco"
    recipe["scene"]["extra"][-1]["role"] = "triplet_cvae"
    path = tmp_path / "eval.yaml"
    path.write_text(yaml.safe_dump(recipe))
    with pytest.raises(InputError, match="unknown role 'triplet_cvae'") as err:
        load_recipe(path)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)
