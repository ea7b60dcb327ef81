"""Sampling speed against a same-run MDM-reference-style loop, per sample and per denoiser call.

    .venv/bin/python benchmarks/bench_sampling.py [--threads 2] [--batches 8 32] [--reps 3] [--tiny] \
        [--interval STEPS GUIDED ...] [--ratio-only]

Baseline, written here from MDM's published architecture and sampling procedure (Tevet et al. 2023:
512-d, 8 post-norm layers, 4 heads, FF 1024, GELU, one text+time token in front of the frames,
sequence-first; classifier-free guidance as two separate model calls per step, conditional and
unconditional, combined ``u + w (c − u)``; 50 ancestral DDPM steps; fp32 under ``torch.no_grad``).
It is an independent model class, not sceneadapt's backbone, so the ratio says what the whole
sceneadapt path costs against the reference's way of sampling at the same size and batch.

The per-sample table gives each stage at the paper's sampling (DDIM 50, fp32) and at ``sceneadapt generate``'s
defaults (the sampler quality table's sampler and steps, :func:`~sceneadapt.diffusion.default_sampling`), in fp32
and at ``--precision auto`` (bf16 autocast where the CPU has native bf16, else the fp32 rows alone), each as
the ratio to the same run's reference loop.

sceneadapt rows use the real stage modules at MDM size with random weights (speed does not depend on
them): Stage 0 text CFG (one batched 2B call per step) and Stage 2 text + scene dual CFG (one 3B
call per step, ViT once, SceneCo keys/values cached, CaKey skipped under the all-zero keyframe mask).
Each stage's sampling is run once with a recording sampler to capture its denoiser and stacked
conditions and to time the per-sample setup (scene encoding, stacking); the per-step cost is then the
best of ``--reps`` timed denoiser calls inside the run's static cache (declared with the 50-step run's
timesteps, t one of them). On CPU a stacked batch above ``CPU_TOKENS_PER_CALL`` frame tokens runs in
row chunks (``diffusion/guidance.py``); the "one call" rows time the same step as a single K·B-row
backbone call, for comparison. Every sampler makes one call per
step (its update is a few elementwise ops), so s/sample = (setup + steps × step) / B for each sampler
and step count; the reference's step is timed as a whole (two calls and its DDPM update).
With guidance on an interval of noise levels (``--interval STEPS GUIDED``: GUIDED of STEPS steps run
all three terms, the others the text term alone), s/sample = (setup + GUIDED × step + (STEPS −
GUIDED) × solo step) / B, the solo step timed the same way (a GuidedDenoiser whose interval holds no
step). The "calls / sample" column counts term evaluations per sample (the reference: 2 × 50);
``--ratio-only`` times only what the per-sample table needs.

Columns: wall clock, and this process's CPU time / threads ("CPU": what it costs with the cores to
itself; on a shared machine the wall clock also counts other jobs). GFLOP/s count matmuls and
attention (``torch.utils.flop_counter``) against the fp32 GEMM peak of the same run (2048³).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import tempfile
from pathlib import Path

import torch
from bench_denoiser import flop_counter, gemm_peak, timed
from torch import Tensor, nn

import sceneadapt.stages.common as stage_common
from sceneadapt.diffusion import DiffusionSchedule, default_sampling
from sceneadapt.diffusion.samplers import SamplingOptions, sampling_region
from sceneadapt.precision import bf16_support, cpu_bf16_flags, cpu_model_name, resolve_precision
from sceneadapt.stages.checkpoint import write_checkpoint
from sceneadapt.stages.common import Conditions

SAMPLER_LABELS = {"ddim": "DDIM", "ddpm": "DDPM", "dpm++2m": "DPM++(2M)"}


# --------------------------------------------------------------------------- the reference
class ReferenceMDM(nn.Module):
    """MDM's denoiser as published: x0 prediction, sequence-first post-norm transformer encoder."""

    def __init__(self, nfeats=263, text_dim=512, d=512, layers=8, heads=4, ff=1024, max_len=5000):
        super().__init__()
        pos = torch.arange(max_len)[:, None]
        freq = torch.exp(torch.arange(0, d, 2) * (-math.log(10000.0) / d))
        pe = torch.zeros(max_len, d)
        pe[:, 0::2], pe[:, 1::2] = torch.sin(pos * freq), torch.cos(pos * freq)
        self.register_buffer("pe", pe)
        self.pose_in = nn.Linear(nfeats, d)
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.text_in = nn.Linear(text_dim, d)
        self.encoder = nn.TransformerEncoder(nn.TransformerEncoderLayer(d, heads, ff, 0.1, "gelu"), layers,
                                             enable_nested_tensor=False)
        self.pose_out = nn.Linear(d, nfeats)

    def forward(self, x: Tensor, t: Tensor, text: Tensor) -> Tensor:
        """``x (B, T, F)``, ``t (B,)``, ``text (B, D)`` (zeros: unconditional) -> x0 ``(B, T, F)``."""
        cond = self.time_mlp(self.pe[t]) + self.text_in(text)  # (B, d)
        seq = torch.cat([cond[None], self.pose_in(x).permute(1, 0, 2)], 0)  # (1 + T, B, d)
        seq = seq + self.pe[: seq.shape[0], None]
        return self.pose_out(self.encoder(seq)[1:]).permute(1, 0, 2)


def reference_step(model: ReferenceMDM, spaced: DiffusionSchedule, x: Tensor, i: int, text: Tensor, w: float = 2.5):
    """One step of the reference loop: two separate calls, CFG on x0, the DDPM posterior + noise."""
    t = torch.full((x.shape[0],), int(spaced.timestep_map[i]), dtype=torch.long)
    with torch.no_grad():
        cond, uncond = model(x, t, text), model(x, t, torch.zeros_like(text))
        x0 = uncond + w * (cond - uncond)
        mean, _, log_var = spaced.q_posterior_mean_variance(x0, x, i)
        return mean + math.exp(0.5 * log_var) * torch.randn_like(x) if i > 0 else mean


# --------------------------------------------------------------------------- sceneadapt stages
def build_stages(size: dict, folder: Path):
    """Stage 0, and a Stage 2 on a Stage 1 (CaKey) adapter file, at ``size``, random weights."""
    from sceneadapt.backbones import MDMConfig
    from sceneadapt.diffusion import DiffusionConfig
    from sceneadapt.scene import VoxelViTConfig
    from sceneadapt.stages import Inbetweening, SceneAware, TextToMotion

    torch.manual_seed(0)
    s0 = TextToMotion(text_encoder=f"hash:{size['text_dim']}", diffusion=DiffusionConfig(steps=1000),
                      backbone=MDMConfig(latent_dim=size["d"], num_layers=size["layers"], num_heads=size["heads"],
                                         ff_size=size["ff"])).eval()
    ckpt = folder / "stage0.ckpt"
    write_checkpoint(s0, ckpt)
    s1 = Inbetweening(base_ckpt=str(ckpt))
    adapters = s1.save_adapter_file(folder / "stage1.safetensors")
    s2 = SceneAware(base_ckpt=str(ckpt), adapters=str(adapters),
                    vit=VoxelViTConfig(width=size["vit"], depth=size["vit_depth"])).eval()
    with torch.no_grad():  # a "trained" SceneCo (its output layer starts at zero)
        for layer in s2.handle.layers["sceneco"]:
            layer.w_o.weight.normal_(0, 0.02)
    return s0, s2


@contextlib.contextmanager
def recording_sampler(record: dict):
    """Replace the stages' sampling loop by one that records ``(denoise_fn, cond, shape)`` and returns zeros."""
    real = stage_common.sample_loop

    def record_loop(sampler, denoise_fn, shape, schedule, *, cond=None, **kw):
        record.update(denoise_fn=denoise_fn, cond=cond, shape=shape)
        return torch.zeros(shape)

    stage_common.sample_loop = record_loop
    try:
        yield
    finally:
        stage_common.sample_loop = real


RUN_T = DiffusionSchedule(1000).respace(50).timestep_map  # the timesteps of the 50-step run timed


def measure_stage_step(model, sample, reps: int, contexts=(), one_call: bool = False, solo: bool = False,
                       autocast_dtype: torch.dtype | None = None) -> dict:
    """Setup time of one ``sample()`` with a recording sampler, then the best per-step call
    (``one_call``: the stacked batch as one backbone call, no row chunks; ``solo``: a step outside a
    guidance interval, the conditional term alone; ``autocast_dtype``: the calls inside the sampling loop's
    one autocast region, as ``--precision`` bf16 runs them)."""
    rec: dict = {}
    with recording_sampler(rec):
        (setup_wall, setup_cpu), = timed(sample, reps=1, warmup=1)
    B = rec["shape"][0]
    x = torch.randn(rec["shape"])
    t = torch.full((B,), int(RUN_T[25]), dtype=torch.long)
    handle = getattr(model, "handle", None)

    fn, cond = rec["denoise_fn"], rec["cond"]
    if one_call:
        fn.tokens_per_call = 1 << 62
    if solo:
        fn.guided_timesteps = frozenset()  # no step inside the interval: every call is the solo term
    with _step_scope(handle, contexts, autocast_dtype):
        fn(x, t, cond)  # the first call of a run fills the static cache ...
        times = timed(lambda: fn(x, t, cond), reps=reps, warmup=0)  # ... the timed ones reuse it
    with _step_scope(handle, contexts, autocast_dtype):
        fn(x, t, cond)
        with flop_counter() as counter:
            fn(x, t, cond)
    return {"setup": (setup_wall, setup_cpu), "step": (min(w for w, _ in times), min(c for _, c in times)),
            "flops": counter.get_total_flops(), "rows": B if solo else B * _terms(cond, B)}


@contextlib.contextmanager
def _step_scope(handle, contexts, autocast_dtype: torch.dtype | None = None):
    """What a sampling run's steps run inside: the loop's no-grad region (inference mode, or no_grad and one
    autocast region) and the adapters' static cache."""
    with contextlib.ExitStack() as stack:
        stack.enter_context(sampling_region(torch.device("cpu"), autocast_dtype))
        if handle is not None:
            stack.enter_context(handle.static_cache(timesteps=RUN_T))
            for c in contexts:
                stack.enter_context(c(handle))
        yield


def _terms(cond, B: int) -> int:
    for v in (cond or {}).values():
        if isinstance(v, Tensor) and v.ndim:
            return v.shape[0] // B
    return 1


@contextlib.contextmanager
def no_cache(handle):
    """The uncached path: the run's static store set aside while the calls run."""
    saved, handle._static_store = handle._static_store, None
    try:
        yield
    finally:
        handle._static_store = saved


# --------------------------------------------------------------------------- report
def machine_line() -> str:
    name = cpu_model_name()
    caps = torch.backends.cpu.get_cpu_capability()
    native = bf16_support("cpu")
    flags = sorted(cpu_bf16_flags()) or ["none"]
    return (f"{name}, {os.cpu_count()} logical CPUs, torch {torch.__version__} ({caps} kernels), native bf16 units: "
            f"{', '.join(flags)} -> --precision auto = {'bf16' if native.native else 'fp32'}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batches", type=int, nargs="+", default=[8, 32])
    ap.add_argument("--frames", type=int, default=196)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--tiny", action="store_true", help="a small model and clip (a smoke test of the script)")
    ap.add_argument("--interval", type=int, nargs=2, action="append", default=[], metavar=("STEPS", "GUIDED"),
                    help="also a Stage 2 DPM++(2M) row of STEPS steps, GUIDED of them with all terms (guidance interval)")
    ap.add_argument("--ratio-only", action="store_true", help="time only the per-sample table's steps")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    size = dict(text_dim=512, d=512, layers=8, heads=4, ff=1024, vit=512, vit_depth=4)
    if args.tiny:
        size = dict(text_dim=16, d=32, layers=2, heads=4, ff=64, vit=32, vit_depth=1)
    frames = args.frames
    defaults = default_sampling()  # what `sceneadapt generate` samples with unless told otherwise
    auto = resolve_precision("auto", "cpu")
    auto_name = "fp32" if auto is None else "bf16"
    peak = gemm_peak(torch.float32, n=256 if args.tiny else 2048)
    print(f"CPU: {machine_line()}")
    print(f"threads {args.threads}; load average (1 min) at start {os.getloadavg()[0]:.2f}; fp32 GEMM peak of this run "
          f"(wall | CPU) {peak[0]:.0f} | {peak[1]:.0f} GFLOP/s; model {size['d']}-d x {size['layers']} layers, "
          f"{size['heads']} heads, FF {size['ff']}; {frames} frames; the reference in fp32, sceneadapt in fp32 and at "
          f"--precision auto (here {auto_name})\n")
    ref = ReferenceMDM(text_dim=size["text_dim"], d=size["d"], layers=size["layers"], heads=size["heads"], ff=size["ff"]).eval()
    spaced = DiffusionSchedule(1000).respace(50)
    with tempfile.TemporaryDirectory() as tmp:
        s0, s2 = build_stages(size, Path(tmp))
        per_sample, per_call = [], []
        for B in args.batches:
            text = torch.randn(B, size["text_dim"])
            x = torch.randn(B, frames, 263)
            ref_step = timed(lambda: reference_step(ref, spaced, x, 25, text), reps=args.reps)
            grid = (torch.rand(B, 1, 24, 24, 24, generator=torch.Generator().manual_seed(B)) > 0.8).float()
            lengths = [frames] * B
            stage0 = lambda **kw: s0.sample(Conditions(text_emb=text), lengths, SamplingOptions(w_t=2.5, progress=False, **kw))  # noqa: E731
            st0 = measure_stage_step(s0, stage0, args.reps)
            scene = lambda **kw: s2.sample(Conditions(text_emb=text, scene=grid), lengths, SamplingOptions(w_t=2.5, w_s=0.5, progress=False, **kw))  # noqa: E731
            no_cakey = lambda h: h.disabled("cakey")  # noqa: E731  (as SceneAware.denoiser does under m = 0)
            no_sceneco = lambda h: h.disabled("sceneco")  # noqa: E731
            st2 = measure_stage_step(s2, scene, args.reps, (no_cakey,))
            at_auto = {"fp32": (st0, st2)}  # each stage's step in fp32 and at --precision auto
            if auto is not None:
                at_auto[auto_name] = (measure_stage_step(s0, lambda: stage0(autocast_dtype=auto), args.reps, autocast_dtype=auto),
                                      measure_stage_step(s2, lambda: scene(autocast_dtype=auto), args.reps, (no_cakey,),
                                                         autocast_dtype=auto))
            st2_solo = measure_stage_step(s2, scene, args.reps, (no_cakey,), solo=True) if args.interval else None
            ref_s = [min(t[k] for t in ref_step) for k in (0, 1)]
            for k, label in ((0, "wall"), (1, "CPU")):
                base = 50 * ref_s[k] / B
                per_sample.append((B, label, "MDM reference loop: text CFG, 2 calls/step, DDPM", 50, 100, base, 1.0))
                runs = [("DDIM, the paper's", 50, "fp32")] + [
                    (f"{SAMPLER_LABELS[defaults.sampler]} {defaults.spacing}, generate's defaults", defaults.steps, p)
                    for p in at_auto]
                for i, (name, K) in enumerate((("sceneadapt Stage 0: text CFG, 2 terms batched per step", 2),
                                               ("sceneadapt Stage 2: text+scene dual CFG, 3 terms batched per step", 3))):
                    for sampler, steps, precision in runs:
                        st = at_auto[precision][i]
                        s = (st["setup"][k] + steps * st["step"][k]) / B
                        per_sample.append((B, label, f"{name}, {sampler}, {precision}", steps, K * steps, s, base / s))
                for steps, guided in args.interval:
                    s = (st2["setup"][k] + guided * st2["step"][k] + (steps - guided) * st2_solo["step"][k]) / B
                    per_sample.append((B, label, f"sceneadapt Stage 2: dual CFG on {guided} of the steps, the text term "
                                                 f"alone on the others, DPM++(2M)", steps, 3 * guided + steps - guided, s,
                                       base / s))
            if args.ratio_only:
                call_rows = [("Stage 0 step (text CFG)", st0["rows"], [st0["step"]], st0["flops"]),
                             ("Stage 2 step, SceneCo cached", st2["rows"], [st2["step"]], st2["flops"])]
                if st2_solo is not None:
                    call_rows.append(("Stage 2 solo step (text term alone)", st2_solo["rows"], [st2_solo["step"]],
                                      st2_solo["flops"]))
                per_call.append((B, call_rows, None, None, None, None))
                continue
            with flop_counter() as fc, torch.no_grad():
                ref(x, torch.full((B,), 500), text)
            ref_flops = fc.get_total_flops()
            with torch.no_grad():
                ref_call = timed(lambda: ref(x, torch.full((B,), 500), text), reps=args.reps)
            own_call = timed(lambda: _own_call(s0, x, text), reps=args.reps)
            with flop_counter() as fc:
                _own_call(s0, x, text)
            own_flops = fc.get_total_flops()
            st0_one = measure_stage_step(s0, stage0, args.reps, one_call=True)
            st2_uncached = measure_stage_step(s2, scene, args.reps, (no_cakey, no_cache))
            st2_plain = measure_stage_step(s2, scene, args.reps, (no_cakey, no_sceneco))
            st2_one = measure_stage_step(s2, scene, args.reps, (no_cakey,), one_call=True)
            st2_plain_one = measure_stage_step(s2, scene, args.reps, (no_cakey, no_sceneco), one_call=True)
            key_mask = torch.zeros(B, frames, dtype=torch.bool)
            key_mask[:, ::20] = True
            key_mask[:, -1] = True
            keyed = lambda: scene(keyframes=torch.randn(B, frames, 263), key_mask=key_mask)  # noqa: E731
            st2_keys = measure_stage_step(s2, keyed, args.reps)
            st2_cakey = measure_stage_step(s2, keyed, args.reps, (no_sceneco,))

            call_rows = [("reference MDM call", B, ref_call, ref_flops), ("sceneadapt MDM backbone call", B, own_call, own_flops)]
            for name, st in (("Stage 0 step (text CFG)", st0), ("Stage 0 step, one 2B call", st0_one),
                             ("Stage 2 step, SceneCo cached", st2), ("Stage 2 step, SceneCo cached, one 3B call", st2_one),
                             ("Stage 2 step, SceneCo uncached", st2_uncached), ("Stage 2 step, no SceneCo (= CaKey-only, m = 0)", st2_plain),
                             ("Stage 2 step, no SceneCo, one 3B call", st2_plain_one),
                             ("Stage 2 step with keyframes, CaKey + SceneCo cached", st2_keys),
                             ("Stage 2 step with keyframes, CaKey only", st2_cakey)):
                call_rows.append((name, st["rows"], [st["step"]], st["flops"]))
            per_call.append((B, call_rows, st2, st2_plain, st2_keys, st2_cakey))
    print("Per sample, extrapolated to the full run (see the module docstring); x = speed-up over the reference")
    print("| B | clock | configuration | steps | calls / sample | s / sample | x vs reference |")
    print("|---|---|---|---|---|---|---|")
    for B, label, name, steps, calls, s, ratio in sorted(per_sample, key=lambda r: (r[0], r[1] != "wall")):
        print(f"| {B} | {label} | {name} | {steps} | {calls} | {s:.3f} | {ratio:.2f}x |")
    end_peak = gemm_peak(torch.float32, n=256 if args.tiny else 2048)  # a shared machine's load moves it
    print(f"fp32 GEMM peak at the end (wall | CPU) {end_peak[0]:.0f} | {end_peak[1]:.0f} GFLOP/s; % peak below uses the "
          f"higher of the two")
    peak = tuple(max(a, b) for a, b in zip(peak, end_peak))
    print("\nPer denoiser call (best of reps); rows = batch rows the backbone runs; % of this run's fp32 GEMM peak")
    print("| B | call | rows | ms (wall) | ms (CPU) | GFLOP | GFLOP/s (wall) | % peak (wall) | GFLOP/s (CPU) | % peak (CPU) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for B, rows, *_ in per_call:
        for name, n, times, flops in rows:
            w, c = min(t[0] for t in times), min(t[1] for t in times)
            print(f"| {B} | {name} | {n} | {1e3 * w:.1f} | {1e3 * c:.1f} | {flops / 1e9:.2f} | {flops / w / 1e9:.0f} | "
                  f"{100 * flops / w / 1e9 / peak[0]:.0f}% | {flops / c / 1e9:.0f} | {100 * flops / c / 1e9 / peak[1]:.0f}% |")
    print("\nSceneCo (cached) overhead per call over the same call without it (CPU time)")
    print("| B | condition | overhead |")
    print("|---|---|---|")
    for B, _, st2, st2_plain, st2_keys, st2_cakey in per_call:
        if st2 is None:  # --ratio-only
            continue
        print(f"| {B} | text + scene, no keyframes (CaKey skipped) | {100 * (st2['step'][1] / st2_plain['step'][1] - 1):+.0f}% |")
        print(f"| {B} | keyframes every 20 frames (CaKey active) | {100 * (st2_keys['step'][1] / st2_cakey['step'][1] - 1):+.0f}% |")
    print(f"\nload average (1 min) at end {os.getloadavg()[0]:.2f}")
    sys.stdout.flush()


def _own_call(s0, x: Tensor, text: Tensor) -> Tensor:
    with torch.inference_mode():
        return s0.backbone(x, torch.full((x.shape[0],), 500), text)


if __name__ == "__main__":
    main()
