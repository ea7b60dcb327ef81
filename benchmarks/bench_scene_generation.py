"""Text + scene generation speed at MDM size: what Stage 2 sampling costs against Stage 0.

Seconds per sample for 196 frames and 50 DDIM steps at B=32 with the paper's dual CFG (three terms in
one batched backbone call per step; scene encoded once per sample), fp32 and bf16, next to text-only
CFG on the bare Stage 0 model and on CaKey only; GFLOP/s against the GEMM peak measured in the same
run. Each configuration runs ``--measure-steps`` DDIM steps and extrapolates linearly to 50 (the
per-step cost is constant), which the table says. The paper reports 1.69 s per sample on an RTX A5000.

    .venv/bin/python benchmarks/bench_scene_generation.py [--batch 32] [--measure-steps 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from sceneadapt.stages.common import Conditions
from sceneadapt.diffusion.samplers import SamplingOptions


def gemm_peak(dtype: torch.dtype, n: int = 2048, reps: int = 3) -> float:
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    a @ b
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n**3 * reps / (time.perf_counter() - t) / 1e9


def build(tmp: Path):
    """Stage 0 at MDM size (untrained: speed only), Stage 1 (CaKey) and Stage 2 (CaKey + SceneCo + ViT)."""
    import sceneadapt.stages.common as stage_common
    from sceneadapt.diffusion import DiffusionConfig
    from sceneadapt.stages import Inbetweening, SceneAware, TextToMotion

    s0 = TextToMotion(text_encoder="hash:512", diffusion=DiffusionConfig(steps=1000))
    stage_common.write_checkpoint(s0, tmp / "s0.ckpt")
    s1 = Inbetweening(base_ckpt=str(tmp / "s0.ckpt"))
    ad = s1.save_adapter_file(tmp / "s1.safetensors")
    s2 = SceneAware(base_ckpt=str(tmp / "s0.ckpt"), adapters=str(ad))
    return s0.eval(), s1.eval(), s2.eval()


def timed(fn, measure_steps: int) -> tuple[float, float]:
    """(seconds per denoising step, one-off seconds per call) from runs of 1 and 1 + m steps."""
    t = time.perf_counter()
    fn(1)
    one = time.perf_counter() - t
    t = time.perf_counter()
    fn(1 + measure_steps)
    per_step = max((time.perf_counter() - t - one) / measure_steps, 1e-9)
    return per_step, max(one - per_step, 0.0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--frames", type=int, default=196)
    ap.add_argument("--measure-steps", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    B, T = args.batch, args.frames
    with tempfile.TemporaryDirectory() as d:
        s0, s1, s2 = build(Path(d))
        emb = torch.randn(B, 512)
        grid = (torch.rand(B, 1, 24, 24, 24) > 0.85).float()
        rows = []
        for name, dtype in (("fp32", None), ("bf16", torch.bfloat16)):
            peak = gemm_peak(dtype or torch.float32)
            runs = {
                "Stage 0, text CFG (2 terms)": lambda k: s0.sample(Conditions(text_emb=emb), [T] * B, SamplingOptions(w_t=2.5, steps=k, progress=False, autocast_dtype=dtype)),
                "Stage 2, dual CFG, null scene": lambda k: s2.sample(Conditions(text_emb=emb), [T] * B, SamplingOptions(w_t=2.5, w_s=0.5, steps=k, progress=False, autocast_dtype=dtype)),
                "Stage 2, dual CFG, scene (3 terms)": lambda k: s2.sample(Conditions(text_emb=emb, scene=grid), [T] * B, SamplingOptions(w_t=2.5, w_s=0.5, steps=k, progress=False, autocast_dtype=dtype)),
            }
            base = None
            for label, fn in runs.items():
                fn(1)  # warm-up
                per_step, once = timed(fn, args.measure_steps)
                base = base or per_step
                terms = 2 if "2 terms" in label else 3
                # forward FLOPs of the backbone per step: 2 * params-in-matmuls * tokens (attention excluded)
                d, L, ff = 512, 8, 1024
                flops = 2 * terms * B * (T + 1) * L * (4 * d * d + 2 * d * ff)
                rows.append((name, label, per_step, (per_step * 50 + once) / B, per_step / base, flops / per_step / 1e9, peak, once))
    print(f"B={B}, {T} frames, 50 DDIM steps extrapolated from {args.measure_steps} measured, {args.threads} threads, "
          f"torch {torch.__version__}")
    print("| prec | configuration | s/step | one-off s (scene encoding, set-up) | s/sample (50 steps) | step vs Stage 0 | backbone GFLOP/s | GEMM peak GFLOP/s |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]:.2f} | {r[7]:.2f} | {r[3]:.2f} | {r[4]:.2f}x | {r[5]:.0f} | {r[6]:.0f} |")
    print("Paper (RTX A5000): 1.69 s per sample for SceneAdapt.")


if __name__ == "__main__":
    main()
