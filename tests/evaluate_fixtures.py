"""Tiny models for the ``sceneadapt evaluate`` tests, built on the ``tiny_world`` fixture.

Stage 0 and the evaluator train a couple of steps with Lightning (so their checkpoints are the real
``sceneadapt fit`` kind, DataModule state included); the adapter files are written at
initialisation (CaKey/SceneCo start as the identity, so those rows equal Stage 0: the pipeline,
not the model, is under test). The evaluation set uses the *train* split: the tiny world's test
split has fewer than the 32 captions R-precision needs.
"""

from __future__ import annotations

from pathlib import Path

import lightning as L
import torch
import yaml
from tiny_stage_files import TINY, TINY_VIT

from sceneadapt.adapters import CaKeyConfig


def _fit(module, dm, root: Path, steps: int) -> L.Trainer:
    trainer = L.Trainer(max_steps=steps, default_root_dir=root, logger=False, enable_progress_bar=False,
                        enable_model_summary=False, limit_val_batches=0, num_sanity_val_steps=0,
                        enable_checkpointing=False)
    trainer.fit(module, dm)
    return trainer


def build_models(world: Path, out: Path) -> dict[str, Path]:
    """Stage 0, evaluator, Stage 1 (CaKey, LoRA, CaKey sparse=False), Stage 2, single-stage and stride-80 files."""
    from sceneadapt.datamodules.humanml3d import HumanML3DDataModule
    from sceneadapt.metrics.evaluator import ContrastiveEvaluator
    from sceneadapt.stages import Inbetweening, SceneAware, TextToMotion

    out.mkdir(parents=True, exist_ok=True)
    files = {k: out / v for k, v in dict(
        stage0="stage0.ckpt", evaluator="evaluator.ckpt", cakey="cakey.safetensors", lora="lora.safetensors",
        dense="dense.safetensors", stage2="stage2.safetensors", single="single.safetensors",
        stride80="stride80.safetensors").items()}
    torch.manual_seed(0)
    dm = HumanML3DDataModule(str(world / "humanml3d"), batch_size=8, abs_root=True, text_encoder="hash:16")
    _fit(TextToMotion(**TINY), dm, out, 1).save_checkpoint(files["stage0"])
    edm = HumanML3DDataModule(str(world / "humanml3d"), batch_size=8, abs_root=False, text_encoder="hash:16")
    ev = ContrastiveEvaluator(text_encoder="hash:16", width=32, layers=1, heads=2, embed_dim=16)
    _fit(ev, edm, out, 1).save_checkpoint(files["evaluator"])
    base = str(files["stage0"])
    Inbetweening(base_ckpt=base, adapter="cakey").save_adapter_file(files["cakey"])
    Inbetweening(base_ckpt=base, adapter="lora").save_adapter_file(files["lora"])
    Inbetweening(base_ckpt=base, adapter="cakey", cakey=CaKeyConfig(sparse=False)).save_adapter_file(files["dense"])
    SceneAware(base_ckpt=base, adapters=str(files["cakey"]), **TINY_VIT).save_adapter_file(files["stage2"])
    SceneAware(base_ckpt=base, adapters=None, **TINY_VIT).save_adapter_file(files["single"])
    # the stride ablation: sparser keyframes than stage2's (the stage's default, 20), told by the file's training record
    SceneAware(base_ckpt=base, adapters=str(files["cakey"]), keyframe_stride=80, **TINY_VIT).save_adapter_file(files["stride80"])
    return files


def write_recipe(path: Path, world: Path, files: dict[str, Path], out: Path, evalset: Path, **changes) -> Path:
    """An evaluation recipe over the tiny models; ``changes`` replace top-level keys."""
    recipe = {
        "data": {"world": str(world)},
        "evalset": {"path": str(evalset), "num": 48, "seed": 0, "split": "train"},
        "evaluator": str(files["evaluator"]),
        "stage0": str(files["stage0"]),
        "sampling": {"steps": 2, "w_t": 2.5, "batch_size": 24},
        "w_s": [0.0, 0.5, 1.0],
        "protocol": {"replications": 2, "num_samples": 32, "seed": 0},
        "scene": {"sceneadapt": str(files["stage2"]),
                  "extra": [{"name": "SceneCo single-stage", "adapters": str(files["single"]), "w_s": [0.5]},
                            {"name": "SceneCo keyframe stride 80", "adapters": str(files["stride80"]), "w_s": [0.5]},
                            {"name": "absent ablation", "adapters": str(out.parent / "nope.safetensors"),
                             "optional": True}]},
        "inbetween": {"keyframe_stride": 20, "lora": str(files["lora"]), "cakey": str(files["cakey"]),
                      "extra": [{"name": "CaKey w/o sparse modulation", "adapters": str(files["dense"])}]},
        "scene_inbetween": {"keyframe_stride": 40, "split": "train", "clip_stride": 60},  # the tiny world's scene clips
        "out": str(out),
        "save_joints": True,
    }
    recipe.update(changes)
    path.write_text(yaml.safe_dump(recipe, sort_keys=False))
    return path
