"""A transformer of one's own (not MDM) through every command: ``sceneadapt fit`` for Stage 0, 1 and 2 from
recipes that name it by class path, then ``generate``, ``SceneAdaptPipeline`` and ``evaluate``; a Stage 0
checkpoint made from its own weights; the one-line refusals on the way in."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from evaluate_fixtures import _fit
from tiny_backbones import UserDenoiser
from tiny_stage_files import TINY_VIT, finite, write_room

from sceneadapt.commands import main
from sceneadapt.errors import InputError
from sceneadapt.stages import Inbetweening, TextToMotion, load_stage, read_checkpoint
from sceneadapt.stages.checkpoint import stage0_from_weights

pytestmark = pytest.mark.slow  # three tiny fits, then sampling and one tiny evaluation

USER = {"class_path": "tiny_backbones.UserDenoiser", "init_args": {"width": 32, "layers": 2, "heads": 4, "ff": 64}}
TRAINER = {"max_steps": 2, "limit_val_batches": 1, "val_check_interval": 2, "check_val_every_n_epoch": None,
           "log_every_n_steps": 1, "enable_progress_bar": False, "enable_model_summary": False,
           "accelerator": "cpu", "devices": 1}
HML = {"class_path": "sceneadapt.datamodules.HumanML3DDataModule",
       "init_args": {"batch_size": 2, "text_encoder": "hash:16", "max_motion_length": 64}}
EXTENT = [-4.4, 4.4, 0.0, 2.4, -4.0, 4.8]


def fit(root: Path, model: dict, data: dict) -> Path:
    """``sceneadapt fit`` of a recipe; returns the run's checkpoint folder."""
    recipe = {"seed_everything": 1, "model": model, "data": data, "trainer": {**TRAINER, "default_root_dir": str(root)}}
    path = root.parent / f"{root.name}.yaml"
    path.write_text(yaml.safe_dump(recipe))
    assert main(["fit", "-c", str(path)]) == 0
    return root / "checkpoints"


def stage_recipes(world: Path, tmp: Path) -> dict[str, Path]:
    hml = {**HML, "init_args": {**HML["init_args"], "root": str(world / "humanml3d")}}
    s0 = fit(tmp / "stage0", {"class_path": "sceneadapt.stages.TextToMotion",
                              "init_args": {"text_encoder": "hash:16", "backbone": USER, "diffusion": {"steps": 20}}},
             hml) / "last.ckpt"
    s1 = fit(tmp / "stage1", {"class_path": "sceneadapt.stages.Inbetweening", "init_args": {"base_ckpt": str(s0)}},
             hml) / "adapters-last.safetensors"
    vit = {k: v.to_dict() for k, v in TINY_VIT.items()}
    s2 = fit(tmp / "stage2", {"class_path": "sceneadapt.stages.SceneAware",
                              "init_args": {"base_ckpt": str(s0), "adapters": str(s1), **vit, "grid_extent": EXTENT}},
             {"class_path": "sceneadapt.datamodules.SceneAdaptDataModule",
              "init_args": {"root": str(world), "text_encoder": "hash:16", "max_frames": 64, "clip_frames": 64,
                            "grid_extent": EXTENT, "scene_batch_size": 2, "prior_batch_size": 2}}) / "adapters-last.safetensors"
    return {"stage0": s0, "stage1": s1, "stage2": s2}


@pytest.fixture(scope="module")
def runs(tiny_world: Path, tmp_path_factory) -> dict[str, Path]:
    return stage_recipes(tiny_world, tmp_path_factory.mktemp("user_backbone"))


def test_every_stage_trains_and_reloads_the_user_backbone(runs):
    ckpt = read_checkpoint(runs["stage0"])
    assert ckpt["sceneadapt_backbone"] == "tiny_backbones.UserDenoiser"
    assert ckpt["hyper_parameters"]["backbone"] == USER
    s0 = load_stage(runs["stage0"], TextToMotion)
    assert type(s0.backbone) is UserDenoiser and s0.backbone.latent_dim == 32
    assert all(torch.equal(v, ckpt["state_dict"][f"backbone.{k}"]) for k, v in s0.backbone.state_dict().items())
    s1 = Inbetweening.from_adapter_file(runs["stage0"], runs["stage1"])
    assert s1.handle.kinds == ["cakey"] and type(s1.backbone) is UserDenoiser
    config = json.loads(runs["stage2"].with_name("adapters-last.adapter_config.json").read_text())
    assert config["kinds"] == ["cakey", "sceneco"] and config["backbone"]["class"] == "UserDenoiser"
    assert config["signature"] == {"num_blocks": 2, "width": 32, "layout": "batch_first", "prefix_tokens": 1}


def test_generate_samples_each_stage(runs, tmp_path):
    room = write_room(tmp_path / "room.glb")
    common = ["--seconds", "2", "--steps", "2", "--sampler", "ddim", "--video", "none"]
    assert main(["generate", "--ckpt", str(runs["stage0"]), "--text", "a person walks", *common, "--out", str(tmp_path / "t2m")]) == 0
    assert main(["generate", "--ckpt", str(runs["stage0"]), "--adapters", str(runs["stage2"]), "--scene", str(room),
                 "--text", "a person walks", *common, "--out", str(tmp_path / "scene")]) == 0
    for out in ("t2m", "scene"):
        joints = np.load(tmp_path / out / "sample00_joints.npy")
        assert joints.shape == (40, 22, 3) and finite(joints)


def test_the_pipeline_takes_the_user_backbone(runs, tmp_path):
    from sceneadapt.pipeline import SceneAdaptPipeline

    pipe = SceneAdaptPipeline.from_checkpoints(runs["stage0"], runs["stage2"])
    motion = pipe("a person walks to the table", scene=write_room(tmp_path / "room.glb"), seconds=2.0, steps=2, sampler="ddim")
    assert motion.joints.shape == (40, 22, 3) and finite(motion.joints)


def evaluate(world: Path, tmp: Path, stage0: Path, stage2: Path, inbetween: dict, scene: dict | None = None) -> dict[str, dict]:
    """``sceneadapt evaluate`` at tiny size (one replication of 32 samples, 2 steps, an evaluator trained one
    step) over a Stage 0 checkpoint, a Stage 2 adapter file and the ``inbetween`` rows (``scene``: more keys of
    the scene section, e.g. its ``extra`` rows); the rows by role, and the claims under ``"claims"``."""
    from sceneadapt.datamodules.humanml3d import HumanML3DDataModule
    from sceneadapt.metrics.evaluator import ContrastiveEvaluator

    torch.manual_seed(0)
    evaluator = tmp / "evaluator.ckpt"
    edm = HumanML3DDataModule(str(world / "humanml3d"), batch_size=8, abs_root=False, text_encoder="hash:16")
    _fit(ContrastiveEvaluator(text_encoder="hash:16", width=32, layers=1, heads=2, embed_dim=16), edm, tmp, 1
         ).save_checkpoint(evaluator)
    out, recipe = tmp / "report", tmp / "eval.yaml"
    recipe.write_text(yaml.safe_dump({
        "data": {"world": str(world)}, "evaluator": str(evaluator), "stage0": str(stage0),
        "evalset": {"path": str(tmp / "evalset.json"), "num": 32, "seed": 0, "split": "train"},
        "sampling": {"steps": 2, "w_t": 2.5, "batch_size": 32}, "w_s": [1.0],
        "protocol": {"replications": 1, "num_samples": 32, "seed": 0},
        "scene": {"sceneadapt": str(stage2), "scene_term": False, **(scene or {})}, "inbetween": inbetween,
        "scene_inbetween": {"enabled": False}, "out": str(out)}))
    assert main(["evaluate", "-c", str(recipe), "--quiet"]) == 0
    results = json.loads((out / "results.json").read_text())
    tables = results["tables"]
    return {**{r["role"]: r for r in tables["scene_t2m"] + tables["inbetween"]}, "claims": results["claims"]}


def test_evaluate_runs_on_the_user_backbone(runs, tiny_world, tmp_path):
    rows = evaluate(tiny_world, tmp_path, runs["stage0"], runs["stage2"], {"keyframe_stride": 20, "cakey": str(runs["stage1"])})
    assert {"stage0", "sceneadapt", "cakey"} <= set(rows)
    assert all(np.isfinite(rows[r]["metrics"]["fid"]["mean"]) for r in ("stage0", "sceneadapt"))


def test_a_stage0_checkpoint_from_the_models_own_weights(tmp_path):
    torch.manual_seed(0)
    trained = UserDenoiser(nfeats=263, text_dim=16, **USER["init_args"])
    weights = tmp_path / "weights.pt"
    torch.save(trained.state_dict(), weights)
    with pytest.raises(InputError, match="bare state dict .*stage0_from_weights"):
        load_stage(weights)
    mean, std = torch.linspace(-1, 1, 263), torch.linspace(0.5, 2, 263)
    s0 = stage0_from_weights(tmp_path / "stage0.ckpt", USER, weights, text_encoder="hash:16", mean=mean, std=std,
                             diffusion={"steps": 20})
    model = load_stage(s0, TextToMotion)
    assert all(torch.equal(a, b) for a, b in zip(model.backbone.state_dict().values(), trained.state_dict().values()))
    assert torch.equal(model.std, std)
    stage1 = Inbetweening(base_ckpt=str(s0))  # the adaptation stages build on it as on a fitted one
    assert type(stage1.backbone) is UserDenoiser and stage1.handle.spec.layout == "batch_first"
    with pytest.raises(InputError, match="do not fit tiny_backbones.UserDenoiser"):
        stage0_from_weights(tmp_path / "x.ckpt", {**USER, "init_args": {**USER["init_args"], "width": 64}}, weights,
                            text_encoder="hash:16", mean=mean, std=std)


def test_refusals_name_the_fault(tmp_path, capsys):
    from tiny_stage_files import write_stage0

    ckpt = torch.load(write_stage0(tmp_path / "s0.ckpt"), weights_only=True)
    assert ckpt["sceneadapt_backbone"] == "sceneadapt.backbones.MDM"
    torch.save({**ckpt, "sceneadapt_backbone": "tiny_backbones.UserDenoiser"}, tmp_path / "relabelled.ckpt")
    with pytest.raises(InputError, match="records a tiny_backbones.UserDenoiser backbone but its hyperparameters build "
                                         "sceneadapt.backbones.MDM"):
        load_stage(tmp_path / "relabelled.ckpt")
    other = tmp_path / "other.ckpt"
    torch.save({"state_dict": {"w": torch.zeros(1)}, "hyper_parameters": {"_class_path": "my_pkg.MyModule", "lr": 1.0}}, other)
    with pytest.raises(InputError, match="holds my_pkg.MyModule, not a Stage 0 checkpoint.*docs/backbones.md"):
        Inbetweening(base_ckpt=str(other))
    with pytest.raises(InputError, match="cannot import 'tiny_backbones.Nope'"):
        TextToMotion(text_encoder="hash:16", backbone={"class_path": "tiny_backbones.Nope"})
    with pytest.raises(InputError, match="backbone.init_args.*depth"):
        TextToMotion(text_encoder="hash:16", backbone={**USER, "init_args": {"depth": 3}})
    with pytest.raises(InputError, match="lacks \\['nfeats', 'text_dim', 'latent_dim', 'backbone_spec'\\]"):
        TextToMotion(text_encoder="hash:16", backbone={"class_path": "tiny_backbones.EncoderMotionModel"})


def _python_blocks(page: Path) -> dict[str, str]:
    """``{"## heading": code}``: the one python block under each second-level heading of a page."""
    sections = re.split(r"^(?=## )", page.read_text(), flags=re.M)
    found = {s.splitlines()[0]: re.findall(r"^```python\n(.*?)^```$", s, flags=re.M | re.S) for s in sections}
    return {heading: blocks[0] for heading, blocks in found.items() if len(blocks) == 1}


def test_the_backbones_page_examples_run(tmp_path, monkeypatch):
    """docs/backbones.md's Python, as written: the protocol's example class (importable by the class path the
    page names), a Stage 0 checkpoint from its weights, SceneCo on it, and the training loop."""
    import types

    blocks = _python_blocks(Path(__file__).resolve().parents[1] / "docs" / "backbones.md")
    monkeypatch.chdir(tmp_path)
    write_room(tmp_path / "room.glb")
    (tmp_path / "HumanML3D").mkdir()
    np.save(tmp_path / "HumanML3D" / "Mean.npy", np.zeros(263, np.float32))
    np.save(tmp_path / "HumanML3D" / "Std.npy", np.ones(263, np.float32))
    models = types.ModuleType("my_pkg.models")
    exec(compile(blocks["## The protocol"], "docs/backbones.md", "exec"), models.__dict__)
    monkeypatch.setitem(sys.modules, "my_pkg", types.ModuleType("my_pkg"))
    monkeypatch.setitem(sys.modules, "my_pkg.models", models)
    torch.manual_seed(0)
    torch.save(models.MyDenoiser(263, 16, width=64).state_dict(), tmp_path / "my_denoiser.pt")
    exec(compile(blocks["## Bringing your model through every command"], "docs/backbones.md", "exec"), {})
    assert type(load_stage(tmp_path / "stage0_mine.ckpt").backbone) is models.MyDenoiser
    scope = dict(models.__dict__)
    exec(compile(blocks["## SceneCo on your own model"], "docs/backbones.md", "exec"), scope)
    assert scope["x0"].shape == (1, 40, 263) and (scope["x0"] - scope["bare"]).abs().max() < 1e-5  # identity at init
    assert (tmp_path / "my_sceneco.safetensors").is_file()
    before = [p.detach().clone() for p in scope["handle"].trainable_parameters()]
    exec(compile(blocks["## A training loop"], "docs/backbones.md", "exec"), scope)
    after = scope["handle"].trainable_parameters()
    assert any(not torch.equal(a, b) for a, b in zip(before, after)) and torch.isfinite(scope["loss"])
