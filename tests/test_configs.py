"""One config per part, end to end: every recipe parses into the typed configs, old recipes
and files written before the configs existed still load, and a field added to one config reaches
recipes, the module, the adapter file and back without any other edit."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
import yaml
from safetensors.torch import load_file

from sceneadapt.adapters import CaKeyConfig, LoRAConfig, SceneCoConfig
from sceneadapt.backbones import MDMConfig
from sceneadapt.commands import main
from sceneadapt.diffusion import DiffusionConfig, LossConfig, SamplingConfig
from sceneadapt.errors import InputError
from sceneadapt.scene import LocalGridSpec
from sceneadapt.stages import Inbetweening, SceneAware, TextToMotion, load_stage
from sceneadapt.stages.migrate import LEGACY_KEYS, migrate_init_args, migrate_recipe
from sceneadapt.stages.optim import OptimConfig

REPO = Path(__file__).resolve().parents[1]
LEGACY = REPO / "tests" / "fixtures" / "legacy_adapters"
LEGACY_RECIPES = REPO / "tests" / "fixtures" / "legacy_recipes"
TRAINING = sorted(p for p in (REPO / "recipes").rglob("*.yaml") if "eval" not in p.parts and "ablations" not in p.parts)
OVERLAYS = sorted((REPO / "recipes" / "ablations").glob("*.yaml"))


def print_config(capsys, *args: str) -> tuple[dict, str]:
    """``sceneadapt fit ARGS --print_config`` in this process: (the parsed config, stderr)."""
    with pytest.raises(SystemExit) as e:
        main(["fit", *args, "--print_config"])
    assert e.value.code in (0, None)
    out = capsys.readouterr()
    return yaml.safe_load(out.out), out.err


# --------------------------------------------------------------------------- recipes
@pytest.mark.parametrize("recipe", TRAINING, ids=lambda p: str(p.relative_to(REPO)))
def test_every_training_recipe_parses_into_the_typed_configs(recipe, capsys):
    cfg, err = print_config(capsys, "-c", str(recipe))
    assert "old recipe keys" not in err  # the shipped recipes use the new keys
    init = cfg["model"]["init_args"]
    if yaml.safe_load(recipe.read_text())["model"]["class_path"].startswith("sceneadapt.stages."):
        assert {"optim", "losses", "sampling"} <= set(init) and "lr" not in init
        assert set(init["optim"]) == {"lr", "weight_decay", "warmup_steps", "decay", "min_lr_ratio"}


@pytest.mark.parametrize("overlay", OVERLAYS, ids=lambda p: p.stem)
def test_every_ablation_overlay_composes_after_its_stage(overlay, capsys):
    base = REPO / "recipes" / "demo" / ("stage1_cakey.yaml" if overlay.stem.startswith("cakey") else "stage2_sceneco.yaml")
    cfg, err = print_config(capsys, "-c", str(base), "-c", str(overlay))
    assert "old recipe keys" not in err
    want = yaml.safe_load(overlay.read_text())["model"]["init_args"]
    for key, value in want.items():
        got = cfg["model"]["init_args"][key]
        assert (got == value) if not isinstance(value, dict) else all(got[k] == v for k, v in value.items())


def test_demo_script_overrides_still_apply(capsys, tmp_path):
    """scripts/demo.sh passes these on the command line (base checkpoint, adapter file, step budget)."""
    text = (REPO / "scripts" / "demo.sh").read_text()
    for flag in ("--model.init_args.base_ckpt=", "--model.init_args.adapters=", "--trainer.max_steps=",
                 "--data.init_args.root="):
        assert flag in text
    # every Stage 2 fit of the full profile (SceneCo, its three ablations and the two triplet baselines) gets the
    # profile's Stage 2 steps
    stage2_fits = [line for line in text.splitlines() if '$(steps "$S2_STEPS")' in line]
    assert len(stage2_fits) == 6
    cfg, _ = print_config(capsys, "-c", str(REPO / "recipes/demo/stage2_sceneco.yaml"), "--model.init_args.base_ckpt=a.ckpt",
                          "--model.init_args.adapters=b.safetensors", "--data.init_args.root=w", "--trainer.max_steps=8",
                          "--trainer.val_check_interval=2", f"--trainer.default_root_dir={tmp_path}")
    init = cfg["model"]["init_args"]
    assert (init["base_ckpt"], init["adapters"], cfg["trainer"]["max_steps"], cfg["data"]["init_args"]["root"]) == (
        "a.ckpt", "b.safetensors", 8, "w")
    assert init["keyframe_free_prob"] == 0.5  # both demos' Stage 2: half the scene samples keyframe-free (the recipe's)
    assert init["vit"]["width"] == 128 and init["grid_extent"] == cfg["data"]["init_args"]["grid_extent"]


@pytest.mark.parametrize("recipe", sorted((REPO / "recipes" / "eval").glob("*.yaml")), ids=lambda p: p.stem)
def test_every_evaluation_recipe_parses_into_its_typed_sections(recipe):
    from sceneadapt.eval.recipe import EvalRecipe, SamplingSpec, load_recipe

    r = load_recipe(recipe)
    assert isinstance(r, EvalRecipe) and isinstance(r.sampling, SamplingSpec) and r.data.humanml3d and r.data.trumans
    assert r.out == yaml.safe_load(recipe.read_text())["out"]
    rows = r.scene_methods() + r.inbetween_methods()
    assert all(m.source for m in rows) and (r.stage0 is not None or not rows)


@pytest.mark.parametrize("stage", ["stage0_t2m", "stage2_sceneco"])
def test_the_demo_evaluation_guides_as_the_demo_recipes_sample(stage, capsys):
    """The observer checks sample at the Stage 0 recipe's settings, `generate` with a Stage 2 adapter file at
    the Stage 2 recipe's (the file carries them) and the report at the evaluation recipe's: all skip guidance
    at the pure-noise step only (docs/sampling.md, "No guidance at the pure-noise step"), so what the checks
    judge and the demo's samples show is what the report measures."""
    from sceneadapt.diffusion import DiffusionSchedule, interval_timesteps
    from sceneadapt.eval.recipe import load_recipe

    cfg, _ = print_config(capsys, "-c", str(REPO / f"recipes/demo/{stage}.yaml"))
    sampling = cfg["model"]["init_args"]["sampling"]
    evaluation = load_recipe(REPO / "recipes/eval/demo.yaml").sampling
    assert tuple(sampling["guidance_interval"]) == tuple(evaluation.guidance_interval)
    assert sampling["w_t"] == evaluation.w_t
    if stage == "stage0_t2m":  # Stage 0's diffusion is the one every stage samples
        T = cfg["model"]["init_args"]["diffusion"]["steps"]
        guided = interval_timesteps(DiffusionSchedule(T).alphas_cumprod, range(T), evaluation.guidance_interval)
        assert guided == list(range(T - 1))  # t = T-1 alone is unguided, whichever steps a sampler takes


# --------------------------------------------------------------------------- old recipes
@pytest.mark.parametrize("old", sorted(LEGACY_RECIPES.glob("*.yaml")), ids=lambda p: p.stem)
def test_old_recipes_read_as_the_new_keys_and_migrate_recipe_writes_the_same(old, capsys, tmp_path):
    overlay = old.stem.startswith("ablation")
    args = ["-c", str(REPO / "recipes/demo/stage1_cakey.yaml")] if overlay else []
    read, err = print_config(capsys, *args, "-c", str(old))
    assert "old recipe keys read as the new ones" in err and "sceneadapt migrate-recipe" in err
    converted = tmp_path / "new.yaml"
    assert main(["migrate-recipe", str(old), "-o", str(converted)] + (["--stage"] if overlay else [])) == 0
    capsys.readouterr()
    written, err = print_config(capsys, *args, "-c", str(converted))
    assert "old recipe keys" not in err
    assert written["model"] == read["model"]
    # every old key's value is under its new name
    for key, value in yaml.safe_load(old.read_text())["model"]["init_args"].items():
        if key in LEGACY_KEYS and not str(value).startswith("${"):
            section, field = LEGACY_KEYS[key].split(".")
            assert read["model"]["init_args"][section][field] == value, key


def test_old_override_flags_are_renamed(capsys):
    cfg, err = print_config(capsys, "-c", str(REPO / "recipes/demo/stage2_sceneco.yaml"), "--model.init_args.sceneco_heads=2",
                            "--model.init_args.lr=3e-4")
    assert cfg["model"]["init_args"]["sceneco"]["heads"] == 2 and cfg["model"]["init_args"]["optim"]["lr"] == 3e-4
    assert "--model.init_args.sceneco_heads is now --model.init_args.sceneco.heads" in err


def test_migration_refuses_two_values_for_one_field_and_leaves_other_models_alone():
    with pytest.raises(InputError, match="lr.*conflicts with model.init_args.optim.lr"):
        migrate_init_args({"lr": 1e-3, "optim": {"lr": 1e-4}})
    assert migrate_init_args({"lr": 1e-3, "optim": {"lr": 1e-3}})[0] == {"optim": {"lr": 1e-3}}
    evaluator = {"model": {"class_path": "sceneadapt.metrics.evaluator.ContrastiveEvaluator", "init_args": {"lr": 1e-3}}}
    assert migrate_recipe(evaluator) == (evaluator, [])


# --------------------------------------------------------------------------- files written before the configs
def _same_tensors(handle, path: Path) -> None:
    from sceneadapt.adapters.io import adapter_tensors

    saved, ours = load_file(str(path)), adapter_tensors(handle)
    assert set(saved) == set(ours)
    for k, v in saved.items():
        assert torch.equal(ours[k].cpu(), v), k


def test_adapter_files_written_before_the_configs_still_load():
    base = LEGACY / "stage0.ckpt"
    cakey = Inbetweening.from_adapter_file(base, LEGACY / "cakey.safetensors")
    assert cakey.handle.configs["cakey"] == CaKeyConfig(adaptive=False, modulator="linear")
    _same_tensors(cakey.handle, LEGACY / "cakey.safetensors")
    lora = Inbetweening.from_adapter_file(base, LEGACY / "lora.safetensors")
    assert lora.adapter_kind == "lora" and lora.handle.configs["lora"] == LoRAConfig(rank=2, alpha=4.0)
    _same_tensors(lora.handle, LEGACY / "lora.safetensors")
    s2 = SceneAware.from_adapter_file(base, LEGACY / "sceneco_vit.safetensors")
    assert s2.handle.configs["sceneco"] == SceneCoConfig(scene_dim=32, num_patches=8, heads=2, mask_text_token=False)
    assert s2.handle.configs["cakey"] == CaKeyConfig(adaptive=False, modulator="linear") and s2.has_cakey
    vit = s2.scene_encoder.config
    assert (vit.grid_size, vit.patch_size, vit.width, vit.depth, vit.heads) == (12, 6, 32, 1, 2)
    assert s2.grid_spec == LocalGridSpec.from_flat_extent([-2.0, 2.0, 0.0, 2.0, -1.5, 2.5], shape=(12, 12, 12))
    _same_tensors(s2.handle, LEGACY / "sceneco_vit.safetensors")
    # these files record no sampling defaults: the stages' own
    assert cakey.sampling == lora.sampling == s2.sampling == SamplingConfig()


def test_checkpoints_written_before_the_configs_still_load():
    s0 = load_stage(LEGACY / "stage0.ckpt", TextToMotion)
    assert s0.backbone_config == MDMConfig(latent_dim=32, num_layers=2, num_heads=2, ff_size=64)
    assert s0.diffusion_config == DiffusionConfig(steps=20)
    assert s0.optim == OptimConfig(lr=3e-4, warmup_steps=5, decay="cosine") and s0.losses == LossConfig(lambda_vel=50.0)
    assert torch.equal(s0.mean, torch.linspace(-1, 1, 263))
    stage1 = load_stage(LEGACY / "stage1_cakey.ckpt", Inbetweening, base_ckpt=str(LEGACY / "stage0.ckpt"))
    assert stage1.handle.configs["cakey"] == CaKeyConfig(adaptive=False, modulator="linear")
    assert stage1.keyframe_loss_weight == 2.0
    stage2 = load_stage(LEGACY / "stage2.ckpt", SceneAware, base_ckpt=str(LEGACY / "stage0.ckpt"),
                        adapters=str(LEGACY / "cakey.safetensors"))
    assert stage2.handle.configs["sceneco"].heads == 2 and not stage2.handle.configs["sceneco"].mask_text_token
    assert stage2.scene_encoder.config.grid_size == 12
    # the weights are the checkpoint's
    ref = torch.load(LEGACY / "stage2.ckpt", weights_only=True)["state_dict"]
    ours = stage2.state_dict()
    assert all(torch.equal(ours[k], v) for k, v in ref.items())
    # and what they save now is the nested form, which loads as it is
    assert stage2.hparams["sceneco"]["heads"] == 2 and "sceneco_heads" not in stage2.hparams


# --------------------------------------------------------------------------- a field added to one config
PROBE = """
import sys
from pathlib import Path

import yaml
from tiny_stage_files import write_stage0

from sceneadapt.adapters import read_adapter_config
from sceneadapt.commands import main
from sceneadapt.stages import SceneAware
from sceneadapt.training.cli import build_cli

repo, tmp = Path(sys.argv[1]), Path(sys.argv[2])
overlay = tmp / "probe.yaml"
overlay.write_text("model:\\n  init_args:\\n    sceneco:\\n      probe_gain: 0.25\\n")
for extra, want in (([], 0.0), (["-c", str(overlay)], 0.25)):
    try:
        main(["fit", "-c", str(repo / "recipes/stage2_sceneco.yaml"), *extra, "--print_config"])
    except SystemExit:
        pass
base = write_stage0(tmp / "stage0.ckpt")
recipe = {"model": {"class_path": "sceneadapt.stages.SceneAware",
                    "init_args": {"base_ckpt": str(base), "vit": {"width": 32, "depth": 1, "heads": 2},
                                  "sceneco": {"heads": 2, "probe_gain": 0.25}}},
          "data": {"class_path": "stage_fakes.FakeDataModule"}, "trainer": {"logger": False}}
(tmp / "tiny.yaml").write_text(yaml.safe_dump(recipe))
cli = build_cli(["-c", str(tmp / "tiny.yaml"), f"--trainer.default_root_dir={tmp}"], run=False)
print("MODULE", cli.model.handle.configs["sceneco"].probe_gain)
path = cli.model.save_adapter_file(tmp / "s2.safetensors")
print("FILE", read_adapter_config(path)["configs"]["sceneco"]["probe_gain"])
print("RESTORED", SceneAware.from_adapter_file(base, path).handle.configs["sceneco"].probe_gain)
"""


def test_a_field_added_to_scene_co_config_alone_reaches_recipes_module_and_adapter_file(tmp_path):
    """Copy the package, add one line to SceneCoConfig (nothing else), and follow the new field through
    ``--print_config``, a recipe that sets it, the built module, the adapter file and its rebuild."""
    src = tmp_path / "src"
    shutil.copytree(REPO / "src" / "sceneadapt", src / "sceneadapt", ignore=shutil.ignore_patterns("__pycache__"))
    sceneco = src / "sceneadapt" / "adapters" / "sceneco.py"
    text = sceneco.read_text()
    anchor = "    mask_text_token: bool = True\n"
    assert text.count(anchor) == 1
    sceneco.write_text(text.replace(anchor, anchor + "    probe_gain: float = 0.0  # the throwaway field\n"))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(src), str(REPO / "tests")]), "OMP_NUM_THREADS": "1"}
    run = subprocess.run([sys.executable, "-c", textwrap.dedent(PROBE), str(REPO), str(tmp_path)], env=env,
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    marks = ("MODULE", "FILE", "RESTORED")
    configs = "\n".join(line for line in run.stdout.splitlines() if line.split(" ")[0] not in marks)
    printed = [yaml.safe_load(doc) for doc in re.split(r"^# lightning\.pytorch.*$", configs, flags=re.M)[1:]]
    assert [p["model"]["init_args"]["sceneco"]["probe_gain"] for p in printed] == [0.0, 0.25]
    lines = dict(line.split(" ", 1) for line in run.stdout.splitlines() if line.split(" ")[0] in marks)
    assert lines == {"MODULE": "0.25", "FILE": "0.25", "RESTORED": "0.25"}
