"""Denoiser forward and DDIM+CFG sampling speed at MDM size, against the measured GEMM peak.

    python benchmarks/bench_denoiser.py [--threads 2] [--batches 1 8 32] [--sample-steps 3]

1. Plain matmul peak of this run (fp32, bf16): the best of a few square GEMMs.
2. MDM forward (512 wide, 8 layers, 4 heads, FF 1024; 196 frames + the text/time token = 197 tokens),
   eval mode under ``torch.inference_mode``, fp32 and bf16 autocast, B in --batches: ms per call
   (best of --reps) and achieved GFLOP/s (FLOPs counted by ``torch.utils.flop_counter``: matmuls
   and attention) as a fraction of the GEMM peak. bf16 under inference_mode re-casts the weights
   every call (autocast's cast cache is off there); the sampler avoids that (see samplers.py).
3. Sampling: ``ddim_sample_loop`` with text CFG (one batched 2B call per step) at B = 32 for
   --sample-steps steps, extrapolated linearly to 50 steps (the per-step cost is one denoiser call
   plus a few elementwise ops, so it is constant across steps): seconds per sample.

The machine is shared: every figure is given by the wall clock and by this process's CPU time
divided by the thread count (what the call costs with the cores to itself; the GEMM peak is
measured both ways, so each ratio compares like with like), with the 1-minute load average.
"""

from __future__ import annotations

import argparse
import os
import time

import torch
from torch.utils.flop_counter import FlopCounterMode, flop_registry, sdpa_backward_flop_count, sdpa_flop_count

from sceneadapt.backbones import MDM
from sceneadapt.diffusion import DiffusionSchedule, Guidance, GuidedDenoiser, ddim_sample_loop, stack_conditions

FRAMES = 196


def _cpu_sdpa_flop(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
    return sdpa_flop_count(query_shape, key_shape, value_shape)


def _cpu_sdpa_backward_flop(grad_out_shape, query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
    return sdpa_backward_flop_count(grad_out_shape, query_shape, key_shape, value_shape)


# torch's FLOP counter has formulas for the CUDA attention kernels but, up to at least 2.13, none for the CPU
# flash-attention kernel that scaled_dot_product_attention (and nn.MultiheadAttention) dispatch to on CPU, so
# attention counted as 0 FLOPs here (pytorch/pytorch#195460). The same formulas torch registers for the other
# fused kernels, only where torch has none of its own: dense (a padding mask does not lower the count) and,
# for the backward, with the recomputed scores (2.5x the forward), as torch counts the other kernels.
_aten = torch.ops.aten
CPU_ATTENTION_FLOPS = {
    op: formula for op, formula in ((_aten._scaled_dot_product_flash_attention_for_cpu, _cpu_sdpa_flop),
                                    (_aten._scaled_dot_product_flash_attention_for_cpu_backward, _cpu_sdpa_backward_flop))
    if op not in flop_registry}


def flop_counter() -> FlopCounterMode:
    """A silent ``FlopCounterMode`` that also counts the CPU attention kernels (matmuls, convolutions,
    attention; elementwise work is not counted)."""
    return FlopCounterMode(display=False, custom_mapping=CPU_ATTENTION_FLOPS)


def timed(fn, reps: int, warmup: int = 1) -> list[tuple[float, float]]:
    """``reps`` (wall seconds, CPU seconds of this process / threads) pairs after ``warmup`` calls.

    The CPU-time figure is what the call would take with the cores to itself: on this shared
    machine the wall clock also counts the time other people's jobs held our cores."""
    for _ in range(warmup):
        fn()
    out = []
    threads = torch.get_num_threads()
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        out.append((time.perf_counter() - t0, (time.process_time() - c0) / threads))
    return out


def gemm_peak(dtype: torch.dtype, n: int = 2048, reps: int = 5) -> tuple[float, float]:
    """Best (wall, CPU-time) GFLOP/s of an n×n @ n×n matmul in ``dtype``."""
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    times = timed(lambda: a @ b, reps)
    return tuple(2 * n**3 / min(t[k] for t in times) / 1e9 for k in (0, 1))


def forward_flops(model: MDM, B: int) -> int:
    x, t, c = inputs(model, B)
    with flop_counter() as counter, torch.inference_mode():
        model(x, t, c)
    return counter.get_total_flops()


def inputs(model: MDM, B: int):
    return torch.randn(B, FRAMES, 263), torch.randint(0, 1000, (B,)), torch.randn(B, model.text_dim)


def autocast(dtype: torch.dtype | None):
    return torch.autocast("cpu", dtype=dtype, enabled=dtype is not None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 8, 32])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--sample-steps", type=int, default=3, help="DDIM steps actually run (extrapolated to 50)")
    ap.add_argument("--sample-batch", type=int, default=32)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    peak = {"fp32": gemm_peak(torch.float32), "bf16": gemm_peak(torch.bfloat16)}
    print(f"threads={args.threads}  load average (1 min) at start: {os.getloadavg()[0]:.2f}  torch {torch.__version__}")
    print("GEMM peak (2048^3), wall | CPU-time: " + ", ".join(
        f"{p} {w:.0f} | {c:.0f} GFLOP/s" for p, (w, c) in peak.items()) + "\n")

    model = MDM().eval()  # MDM size, text_dim 512 (CLIP)
    print(f"MDM forward, {FRAMES + 1} tokens, eval + inference_mode; best of {args.reps} calls; "
          "'CPU' columns use this process's CPU time / threads")
    print("| B | precision | ms / call (wall) | ms (CPU) | GFLOP / call | GFLOP/s (wall) | % of GEMM peak (wall) "
          "| GFLOP/s (CPU) | % of GEMM peak (CPU) | bf16 speed-up (CPU) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for B in args.batches:
        flops = forward_flops(model, B)
        x, t, c = inputs(model, B)
        cpu_ms = {}
        for prec, dtype in (("fp32", None), ("bf16", torch.bfloat16)):
            def call():
                with torch.inference_mode(), autocast(dtype):
                    model(x, t, c)

            times = timed(call, args.reps)
            wall, cpu = min(t[0] for t in times), min(t[1] for t in times)
            cpu_ms[prec] = 1e3 * cpu
            gw, gc = flops / wall / 1e9, flops / cpu / 1e9
            speedup = f"{cpu_ms['fp32'] / cpu_ms[prec]:.2f}×"
            print(f"| {B} | {prec} | {1e3 * wall:.1f} | {1e3 * cpu:.1f} | {flops / 1e9:.2f} | {gw:.0f} | "
                  f"{100 * gw / peak[prec][0]:.0f}% | {gc:.0f} | {100 * gc / peak[prec][1]:.0f}% | {speedup} |")

    B, steps = args.sample_batch, args.sample_steps
    text = torch.randn(B, model.text_dim)
    cond = stack_conditions([{"text_emb": text, "uncond": torch.ones(B, dtype=torch.bool)},
                             {"text_emb": text, "uncond": torch.zeros(B, dtype=torch.bool)}])
    denoise = GuidedDenoiser(lambda x_, t_, c_: model(x_, t_, c_["text_emb"], uncond=c_["uncond"]), Guidance.text(2.5))
    schedule = DiffusionSchedule(1000)
    print(f"\nDDIM + text CFG (one 2B = {2 * B} call per step), B = {B}, {FRAMES} frames; "
          f"{steps} of 50 respaced steps run, extrapolated to 50")
    print("| precision | s / step (wall) | s / step (CPU) | s / sample, 50 steps (wall) | s / sample, 50 steps (CPU) |")
    print("|---|---|---|---|---|")
    for prec, dtype in (("fp32", None), ("bf16", torch.bfloat16)):
        def run():
            # `steps` timesteps (any subset costs the same per step: one denoiser call + elementwise ops)
            ddim_sample_loop(denoise, (B, FRAMES, 263), schedule, cond=cond, steps=list(range(1000 - steps, 1000)),
                             autocast_dtype=dtype, progress=False)

        (wall, cpu), = timed(run, reps=1, warmup=0)
        print(f"| {prec} | {wall / steps:.2f} | {cpu / steps:.2f} | {wall / steps * 50 / B:.2f} | {cpu / steps * 50 / B:.2f} |")
    end_peak = {"fp32": gemm_peak(torch.float32), "bf16": gemm_peak(torch.bfloat16)}
    print(f"\nload average (1 min) at end: {os.getloadavg()[0]:.2f}; GEMM peak re-measured at end, wall | CPU: "
          + ", ".join(f"{p} {w:.0f} | {c:.0f}" for p, (w, c) in end_peak.items()) + " GFLOP/s")


if __name__ == "__main__":
    main()
