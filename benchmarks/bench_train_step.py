"""One training step per stage at the demo sizes, against this run's GEMM peak.

    python benchmarks/bench_train_step.py [--threads 2] [--reps 5] [--parameterisation x0]

A step is what the Trainer runs: the stage's ``training_step`` (forward with its adapters + the x0
losses with forward kinematics), ``backward``, gradient clipping at 1.0 and AdamW. Each stage is built
from its demo recipe (``recipes/demo/stage0_t2m.yaml``, ``stage1_cakey.yaml``, ``stage2_sceneco.yaml``:
the model's ``init_args`` and the data's batch sizes), so the table follows the recipes when they change;
Stages 1 and 2 sit on a fresh Stage 0 of the recipe's size (the CaKey file of a fresh Stage 1 frozen under
Stage 2). Batches are random normalised motion (the cost does not depend on the values) padded to
``--frames`` (default: the recipe's window) with lengths drawn in [frames / 2, frames].

FLOPs are counted by ``torch.utils.flop_counter`` over forward and backward (matmuls, convolutions and
attention, the CPU attention kernels included: ``bench_denoiser.flop_counter``); forward kinematics and the
other elementwise work are not counted, so GFLOP/s is a lower bound of the arithmetic done. Each figure is given by the wall clock and by this process's CPU time / threads
(what the step costs with the cores to itself; the shared machine's other jobs inflate the wall
clock), against the GEMM peak of the step's own precision (fp32, or bf16 where it runs) measured the same two
ways in the same run. Where bf16 runs, a third table gives each stage's bf16 step rate over its fp32 one.

``--attention`` prints only each stage's step with SDPA's default CPU kernel and with its math backend, in
fp32 and bf16 (the backend the attention's share of a bf16 step depends on).

A second table splits a profiled step (``torch.profiler``, self time of each op) into the matrix products,
the attention kernels and everything else, each kernel class with its own GFLOP/s, and gives the ceiling:
the share of the peak the step would reach if everything but those kernels took no time. The ceiling is
what the kernels allow at these shapes; the gap between it and the step's share is ours (elementwise work,
copies, the optimiser).

Precision: fp32, and bf16 autocast (what Lightning's ``bf16-mixed`` runs) only where the CPU does bf16
natively (``sceneadapt.precision.bf16_support``: AMX or AVX512-BF16); elsewhere bf16 matmul is emulated (measured 0.28 against fp32's 125 GFLOP/s on an
AVX2 EPYC) and the row is skipped with the reason printed, never run silently.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
from pathlib import Path

import torch
from bench_denoiser import flop_counter, gemm_peak, timed
from omegaconf import OmegaConf
from torch.profiler import ProfilerActivity, profile

from sceneadapt.precision import bf16_support
from sceneadapt.stages import Inbetweening, SceneAware, TextToMotion
from sceneadapt.stages.checkpoint import write_checkpoint

RECIPES = Path(__file__).resolve().parent.parent / "recipes" / "demo"
TEXT_DIM = 384  # MiniLM's width, the demo recipes' encoder (the hash encoder of the same width stands in)


def recipe(name: str) -> tuple[dict, dict]:
    """A demo recipe's resolved ``(model.init_args, data.init_args)``, file paths left out."""
    cfg = OmegaConf.to_container(OmegaConf.load(RECIPES / name), resolve=True)
    model, data = dict(cfg["model"]["init_args"]), dict(cfg["data"]["init_args"])
    for key in ("base_ckpt", "adapters"):
        model.pop(key, None)
    return model, data


def motion_batch(B: int, frames: int, g: torch.Generator, grid: int | None = None) -> dict:
    """``B`` clips padded to ``frames`` (lengths in [frames / 2, frames]); with ``grid``, scene clips
    with a random ``(B, 1, grid, grid, grid)`` occupancy and no text (Stage 2's scene stream)."""
    lengths = torch.randint(frames // 2, frames + 1, (B,), generator=g)
    pad = torch.arange(frames)[None] >= lengths[:, None]
    batch = {"motion": torch.randn(B, frames, 263, generator=g).masked_fill(pad[..., None], 0.0), "pad_mask": pad,
             "lengths": lengths, "text_emb": torch.randn(B, TEXT_DIM, generator=g)}
    if grid is not None:
        batch.update(scene=(torch.rand(B, 1, grid, grid, grid, generator=g) > 0.9).float(),
                     has_scene=torch.ones(B, dtype=torch.bool), text_emb=torch.zeros(B, TEXT_DIM))
    return batch


def build(tmp: Path, parameterisation: str | None, frames: int | None) -> dict[str, tuple[torch.nn.Module, dict, str]]:
    """The three stage modules of the demo recipes and one batch each: ``name -> (module, batch, size)``."""
    g = torch.Generator().manual_seed(0)
    m0, d0 = recipe("stage0_t2m.yaml")
    m0["text_encoder"] = f"hash:{TEXT_DIM}"
    if parameterisation is not None:
        m0["diffusion"] = {**m0["diffusion"], "parameterisation": parameterisation}
    s0 = TextToMotion(**m0)
    ckpt = write_checkpoint(s0, tmp / "stage0.ckpt")
    m1, d1 = recipe("stage1_cakey.yaml")
    s1 = Inbetweening(base_ckpt=str(ckpt), **m1)
    adapters = s1.save_adapter_file(tmp / "cakey.safetensors")
    m2, d2 = recipe("stage2_sceneco.yaml")
    s2 = SceneAware(base_ckpt=str(ckpt), adapters=str(adapters), **m2)
    b = s0.backbone_config
    T0, T1, T2 = (frames or d["max_motion_length" if "max_motion_length" in d else "max_frames"] for d in (d0, d1, d2))
    B0, B1, B2s, B2p = d0["batch_size"], d1["batch_size"], d2["scene_batch_size"], d2["prior_batch_size"]
    width = f"{b.latent_dim}-d x {b.num_layers}, FF {b.ff_size}"
    vit = m2["vit"]
    return {
        "Stage 0 (MDM)": (s0, motion_batch(B0, T0, g), f"{width}, batch {B0} x {T0}"),
        "Stage 1 (CaKey)": (s1, motion_batch(B1, T1, g), f"hidden {m1['cakey']['hidden']}, batch {B1} x {T1}"),
        "Stage 2 (SceneCo + ViT, CaKey frozen)": (
            s2, {"scene": motion_batch(B2s, T2, g, grid=vit["grid_size"]), "prior": motion_batch(B2p, T2, g)},
            f"ViT {vit['width']}-d x {vit['depth']}, {B2s} + {B2p} x {T2}"),
    }


def step_fns(module: torch.nn.Module, batch: dict, dtype: torch.dtype | None):
    """(forward + losses, backward, optimiser) callables sharing one step's state."""
    module.train()
    module.log = lambda *a, **k: None  # no Trainer here: Lightning's logging is not part of the cost
    params = [p for p in module.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-4)
    state: dict = {}

    def forward():
        # the same random draws every step (timesteps, noise, Stage 1's rollout share of the batch, whose size sets
        # the extra no-grad pass), so the counted, timed and profiled steps are the same work
        torch.manual_seed(0)
        with torch.autocast("cpu", dtype=dtype, enabled=dtype is not None):
            state["loss"] = module.training_step(batch, 0)

    def backward():
        state["loss"].backward()

    def optimise():
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        opt.zero_grad(set_to_none=True)

    return forward, backward, optimise


def op_kind(op: str) -> str:
    """``"attention"``, ``"products"`` (matmuls, convolutions) or ``"other"`` for an op's name, as the FLOP counter
    (``aten.mm``) or the profiler (``aten::mm``) writes it."""
    if "scaled_dot_product" in op or "flash_attention" in op:
        return "attention"
    if op.split("::")[-1].split(".")[-1] in ("mm", "addmm", "bmm", "baddbmm") or "convolution" in op:
        return "products"
    return "other"


def kernel_split(step, flop_counts: dict, reps: int) -> dict[str, tuple[float, float]]:
    """Per-step ``(GFLOP, ms)`` of the matrix products, the attention kernels and the rest ("other", 0 GFLOP),
    from the self time of each op over ``reps`` profiled ``step()`` calls; ``flop_counts`` is the counter's
    ``get_flop_counts()["Global"]`` of one step."""
    flops = {"products": 0.0, "attention": 0.0, "other": 0.0}
    for op, n in flop_counts.items():
        flops[op_kind(str(op))] += n
    step()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(reps):
            step()
    ms = {"products": 0.0, "attention": 0.0, "other": 0.0}
    for event in prof.key_averages():
        ms[op_kind(event.key)] += event.self_cpu_time_total / 1e3 / reps
    return {k: (flops[k] / 1e9, ms[k]) for k in ms}


def attention_backends(args: argparse.Namespace, precisions: list[tuple[str, torch.dtype | None]]) -> None:
    """Each stage's step (best-of wall ms) with SDPA's default CPU kernel (flash) and its math backend, in
    every precision the CPU runs natively, and each one's step rate over fp32 with the default kernel."""
    from torch.nn.attention import SDPBackend, sdpa_kernel

    print(f"threads={args.threads}  fp32 GEMM peak (2048^3, wall) at start: {gemm_peak(torch.float32)[0]:.0f} GFLOP/s; "
          f"best of {args.reps} steps after one warm-up")
    runs = [(f"{prec}, {label}", dtype, backend) for prec, dtype in precisions
            for label, backend in (("flash kernel", None), ("math backend", SDPBackend.MATH))]
    print("| stage | " + " | ".join(f"{name} ms" for name, _, _ in runs) + " | " +
          " | ".join(f"{name} rate / fp32 flash's" for name, _, _ in runs[1:]) + " |")
    print("|---" * (2 * len(runs)) + "|")
    with tempfile.TemporaryDirectory() as tmp:
        for name, (module, batch, _) in build(Path(tmp), args.parameterisation, args.frames).items():
            ms = []
            for _, dtype, backend in runs:
                forward, backward, optimise = step_fns(module, batch, dtype)
                with sdpa_kernel(backend) if backend is not None else contextlib.nullcontext():
                    ms.append(1e3 * min(t[0] for t in timed(lambda: (forward(), backward(), optimise()), args.reps)))
            print(f"| {name} | " + " | ".join(f"{m:.0f}" for m in ms) + " | " +
                  " | ".join(f"{ms[0] / m:.2f}×" for m in ms[1:]) + " |")
    print(f"fp32 GEMM peak at end: {gemm_peak(torch.float32)[0]:.0f} GFLOP/s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--parameterisation", default=None, choices=("x0", "edm"), help="default: the Stage 0 recipe's")
    ap.add_argument("--frames", type=int, default=None, help="padded frames a batch (default: each recipe's window)")
    ap.add_argument("--attention", action="store_true",
                    help="only the attention-backend table: each stage's step with SDPA's flash kernel and its math "
                         "backend, in fp32 and (where native) bf16")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    support = bf16_support("cpu")
    precisions: list[tuple[str, torch.dtype | None]] = [("fp32", None)] + ([("bf16", torch.bfloat16)] if support.native else [])
    if args.attention:
        return attention_backends(args, precisions)
    peaks = {prec: gemm_peak(dtype or torch.float32) for prec, dtype in precisions}
    print(f"threads={args.threads}  load average (1 min) at start: {os.getloadavg()[0]:.2f}  torch {torch.__version__}  "
          f"parameterisation={args.parameterisation or 'as the recipe'}")
    for prec, (w, c) in peaks.items():
        print(f"{prec} GEMM peak (2048^3), wall | CPU-time: {w:.0f} | {c:.0f} GFLOP/s")
    print(f"bf16: {'measured (' + support.reason + ')' if support.native else 'skipped: ' + support.reason + ' (bf16 matmul would be emulated)'}\n")
    print(f"best of {args.reps} steps; 'CPU' columns use this process's CPU time / threads; each row's peak is its own precision's")
    print("| stage | size (recipes/demo) | precision | GFLOP / step | forward + losses ms | backward ms | optimiser ms | step ms (wall) "
          "| step ms (CPU) | GFLOP/s (wall) | % peak (wall) | GFLOP/s (CPU) | % peak (CPU) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    splits, steps_ms = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, (module, batch, size) in build(Path(tmp), args.parameterisation, args.frames).items():
            for prec, dtype in precisions:
                forward, backward, optimise = step_fns(module, batch, dtype)
                with flop_counter() as counter:
                    forward()
                    backward()
                optimise()
                flops = counter.get_total_flops()
                rows = [[timed(fn, reps=1, warmup=0)[0] for fn in (forward, backward, optimise)]  # each phase on its own
                        for _ in range(args.reps)]
                wall = [sum(r[k][0] for k in range(3)) for r in rows]
                cpu = [sum(r[k][1] for k in range(3)) for r in rows]
                best = min(range(args.reps), key=lambda i: wall[i])
                ms = [1e3 * rows[best][k][0] for k in range(3)]
                w, c = min(wall), min(cpu)
                own = peaks[prec]
                steps_ms.setdefault(name, {})[prec] = 1e3 * w
                print(f"| {name} | {size} | {prec} | {flops / 1e9:.2f} | {ms[0]:.0f} | {ms[1]:.0f} | {ms[2]:.0f} | {1e3 * w:.0f} | "
                      f"{1e3 * c:.0f} | {flops / w / 1e9:.0f} | {100 * flops / w / 1e9 / own[0]:.0f}% | "
                      f"{flops / c / 1e9:.0f} | {100 * flops / c / 1e9 / own[1]:.0f}% |")
                split = kernel_split(lambda: (forward(), backward(), optimise()), counter.get_flop_counts()["Global"], args.reps)
                splits.append((name, prec, split))
    print(f"\nwhere a profiled step's time goes (self time of each op, mean of {args.reps} steps; the profiler adds a little "
          "to 'other'); ceiling = the step's GFLOP over the products' and attention's time alone, against the wall peak")
    print("| stage | precision | products: GFLOP, ms, GFLOP/s | attention: GFLOP, ms, GFLOP/s | other ms | profiled step ms "
          "| ceiling (% peak) |")
    print("|---|---|---|---|---|---|---|")
    for name, prec, split in splits:
        (pf, pm), (af, am), (_, om) = split["products"], split["attention"], split["other"]
        cells = [f"{f:.2f}, {m:.0f}, {f / m * 1e3:.0f}" if m > 0 else f"{f:.2f}, 0, -" for f, m in ((pf, pm), (af, am))]
        ceiling = 100 * (pf + af) / ((pm + am) / 1e3) / peaks[prec][0]
        print(f"| {name} | {prec} | {cells[0]} | {cells[1]} | {om:.0f} | {pm + am + om:.0f} | {ceiling:.0f}% |")
    if support.native:
        print("\nbf16 autocast against fp32, the same steps in this run (best-of wall clock):")
        print("| stage | fp32 step ms | bf16 step ms | bf16 step rate / fp32's |")
        print("|---|---|---|---|")
        for name, ms in steps_ms.items():
            print(f"| {name} | {ms['fp32']:.0f} | {ms['bf16']:.0f} | {ms['fp32'] / ms['bf16']:.2f}× |")
    end = gemm_peak(torch.float32)
    print(f"\nload average (1 min) at end: {os.getloadavg()[0]:.2f}; fp32 GEMM peak re-measured at end, wall | CPU: "
          f"{end[0]:.0f} | {end[1]:.0f} GFLOP/s")


if __name__ == "__main__":
    main()
