"""``sceneadapt evaluate`` wall time per 1,000 generated samples at demo size, and the evaluator
path's embeddings/s (global-root → relative conversion + normalisation + embedding).

Models have the demo recipes' sizes (Stage 0 MDM latent 256 × 4 layers, 50-step schedule; voxel
ViT 128 × 2; contrastive evaluator 256 × 2) and are randomly initialised: the cost of sampling and
scoring does not depend on the weights. The world is the embedded world at test size (one room;
captions of its train split, clips of 43–182 frames). A small run (``--num-samples`` entries, one
replication) is timed and extrapolated linearly to 1,000 samples per row (the run is a loop over
fixed-size batches, so time is linear in the sample count); the table says so.

    .venv/bin/python benchmarks/bench_evaluate.py [--num-samples 32] [--steps 10] [--bf16] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import yaml


def _models(root: Path) -> dict[str, Path]:
    import sceneadapt.stages.common as stage_common
    from sceneadapt.backbones import MDMConfig
    from sceneadapt.diffusion import DiffusionConfig
    from sceneadapt.metrics.evaluator import ContrastiveEvaluator
    from sceneadapt.motion import Normalizer
    from sceneadapt.scene import VoxelViTConfig
    from sceneadapt.stages import Inbetweening, SceneAware, TextToMotion

    root.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    s0 = TextToMotion(text_encoder="hash:384", backbone=MDMConfig(latent_dim=256, num_layers=4, num_heads=4, ff_size=512),
                      diffusion=DiffusionConfig(steps=50))
    files = {"stage0": root / "stage0.ckpt", "evaluator": root / "evaluator.ckpt"}
    stage_common.write_checkpoint(s0, files["stage0"])
    ev = ContrastiveEvaluator(text_encoder="hash:384", width=256, layers=2, heads=4, embed_dim=256)
    stats = Normalizer(np.zeros(263, np.float32), np.ones(263, np.float32)).to_dict()
    torch.save({"state_dict": ev.state_dict(), "hyper_parameters": dict(ev.hparams),
                "HumanML3DDataModule": {"abs_root": False, "normalizer": {k: torch.from_numpy(v) for k, v in stats.items()}}},
               files["evaluator"])
    for kind in ("cakey", "lora"):
        files[kind] = Inbetweening(base_ckpt=str(files["stage0"]), adapter=kind).save_adapter_file(root / f"{kind}.safetensors")
    files["stage2"] = SceneAware(base_ckpt=str(files["stage0"]), adapters=str(files["cakey"]),
                                 vit=VoxelViTConfig(width=128, depth=2, heads=4)).save_adapter_file(root / "stage2.safetensors")
    return files


def _embed_rate(num: int, frames: int) -> tuple[float, float]:
    """Embeddings/s of the evaluate path for (B=num, T=frames) global-root clips: conversion + embedding."""
    from sceneadapt.eval.data import to_relative
    from sceneadapt.eval.embedders import ContrastiveEmbedder
    from sceneadapt.metrics.evaluator import ContrastiveEvaluator

    ev = ContrastiveEmbedder(ContrastiveEvaluator(text_encoder="hash:384", width=256, layers=2, heads=4, embed_dim=256),
                             np.zeros(263, np.float32), np.ones(263, np.float32))
    x = torch.randn(num, frames, 263) * 0.1
    lengths = torch.full((num,), frames)
    ev.motion(x[:8], lengths[:8])
    t0 = time.perf_counter()
    rel = to_relative(x, lengths)
    t1 = time.perf_counter()
    ev.motion(rel, lengths)
    t2 = time.perf_counter()
    return num / (t2 - t0), num / (t2 - t1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-samples", type=int, default=32, help="entries per row in the timed run (>= 32)")
    ap.add_argument("--steps", type=int, default=10, help="DDIM steps (the demo recipe's 10)")
    ap.add_argument("--bf16", action="store_true", help="also time the run with bf16 autocast")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--world", help="an existing embedded world (default: write the tiny one to a temp folder)")
    args = ap.parse_args()
    from sceneadapt.datamodules.synthetic import write_world
    from sceneadapt.eval import evaluate

    tmp = Path(tempfile.mkdtemp(prefix="bench_evaluate_"))
    world = Path(args.world) if args.world else tmp / "world"
    if not args.world:
        write_world(world, seed=0, size="tiny")
    files = _models(tmp / "models")
    recipe = {
        "data": {"world": str(world)}, "evalset": {"path": str(tmp / "evalset.json"), "num": 128, "split": "train"},
        "evaluator": str(files["evaluator"]), "stage0": str(files["stage0"]),
        "sampling": {"steps": args.steps, "w_t": 2.5, "batch_size": 64}, "w_s": [0.0, 0.3, 0.5, 1.0, 2.0],
        "protocol": {"replications": 1, "num_samples": args.num_samples, "seed": 0},
        "scene": {"sceneadapt": str(files["stage2"])},
        "inbetween": {"keyframe_stride": 20, "lora": str(files["lora"]), "cakey": str(files["cakey"])},
        "out": str(tmp / "report"),
    }
    # warm-up: evaluation set, SDF cache, indices (not part of a run's steady cost)
    warm = {**recipe, "sampling": {**recipe["sampling"], "steps": 1}, "out": str(tmp / "warm"),
            "protocol": {**recipe["protocol"], "num_samples": 32}}
    (tmp / "warm.yaml").write_text(yaml.safe_dump(warm))
    evaluate.run(tmp / "warm.yaml", log=lambda s: None, device=args.device)
    runs = [("fp32", False)] + ([("bf16", True)] if args.bf16 else [])
    print(f"sceneadapt evaluate at demo size on {args.device} ({torch.get_num_threads()} threads), torch {torch.__version__}; "
          f"{args.num_samples} entries x 1 replication, {args.steps} DDIM steps, extrapolated linearly to 1,000 samples")
    print(f"| {'row':28} | {'precision':9} | {'s/sample':>9} | {'vs Stage 0':>10} | {'s per 1,000':>11} |")
    print(f"|{'-' * 30}|{'-' * 11}|{'-' * 11}|{'-' * 12}|{'-' * 13}|")
    for label, bf16 in runs:
        recipe["sampling"].pop("bf16", None)
        recipe["sampling"]["precision"] = "bf16" if bf16 else "fp32"
        (tmp / "r.yaml").write_text(yaml.safe_dump(recipe))
        t0 = time.perf_counter()
        res, _ = evaluate.run(tmp / "r.yaml", log=lambda s: None, device=args.device)
        total = time.perf_counter() - t0
        rows = [r for r in res["tables"]["scene_t2m"] + res["tables"]["inbetween"] if r["generate_s"] > 0]
        base = next(r for r in rows if r["role"] == "stage0")["metrics"]["seconds_per_sample"]["mean"]
        for r in rows:
            sps = r["metrics"]["seconds_per_sample"]["mean"]
            print(f"| {r['name'][:28]:28} | {label:9} | {sps:9.3f} | {sps / base:9.2f}x | {1000 * sps:11.0f} |")
        generated = len(rows) * args.num_samples
        print(f"| {'whole run (gen + scoring)':28} | {label:9} | {total / generated:9.3f} | {'':>10} | "
              f"{1000 * total / generated:11.0f} |")
        print(f"  {label}: {generated} samples over {len(rows)} rows in {total:.1f} s "
              f"(generation {sum(r['generate_s'] for r in rows):.1f} s); "
              f"timings {json.dumps(res['timings'])}", file=sys.stderr)
    full, embed_only = _embed_rate(256, 196)
    print(f"evaluator path at T=196: {full:.0f} clips/s with the global→relative conversion, "
          f"{embed_only:.0f} embeddings/s embedding alone")


if __name__ == "__main__":
    main()
