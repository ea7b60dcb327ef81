"""Adapter overhead on a denoiser call: what CaKey and SceneCo add to the bare backbone.

Rows, each a ratio against the bare backbone timed in the same process, interleaved round by round so
a busy machine slows every row alike:

- ``empty adapter``: a registered kind that returns its input; the cost of hook dispatch alone
  (fast-path guard hooks + one dispatch hook per block + the layout view);
- ``CaKey (sparse, s_k=20)``: the paper's Stage 1 setting, keyframes every 20 frames plus the last,
  as a sampling run calls it: inside ``handle.static_cache`` with the run's 50 DDIM timesteps declared
  (keyframe projection and time path reused, ``adapters/cakey.py``); ``uncached`` is the same layer
  in its direct (training) form, each call from scratch;
- ``CaKey, no keyframes``: text+scene generation (all-zero mask): CaKey gathers nothing;
- ``CaKey hidden=d/2``, ``hidden=d/4``: a modulator half / a quarter as wide (fewer weights to stream
  at small batch);
- ``CaKey dense (ablation)``: ``sparse=False``, every frame modulated;
- ``CaKey + SceneCo (cached scene)``: scene tokens encoded once (VoxelViT) and SceneCo's keys/values
  folded once per run (static cache), as the sampler does; its ratio against ``CaKey`` alone is the
  SceneCo overhead (goal <= 20 %); ``attn_dim=d/2`` is the same with a half-width attention.

Every adapter row except ``uncached`` runs inside one ``handle.static_cache`` scope entered before the
rounds (a sampling run), so the warm-up round fills it; t is one of the run's timesteps.

The last two columns time the adapter layers' own work inside each call (forward hooks on the
adapter modules), the least noise-prone measure of what an adapter adds; the difference between
the whole-call ratio and it is hook dispatch plus noise.

On CPU with one thread (the default) each call is timed by the thread's own CPU clock, which other
processes on a shared machine cannot inflate; with more threads or on CUDA, by wall clock.

MDM size by default (width 512, 8 layers, 4 heads, FF 1024), 196 frames + 1 text token = 197
tokens, inference mode, fp32. Also prints the matmul peak of this machine and the bare call's
achieved FLOP/s. Usage: ``python benchmarks/bench_adapters.py [--batches 1 32] [--reps 5] [--small]``.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import time

import torch

from sceneadapt.adapters import Adapter, CaKeyConfig, SceneCoConfig, inject, register_adapter
from sceneadapt.backbones import MDM
from sceneadapt.diffusion import DiffusionSchedule
from sceneadapt.scene.vit import VoxelViT


class EmptyAdapter(Adapter):
    kind = "empty"

    def forward(self, h, ctx, layout):
        return h


def matmul_peak(device: str, clock=time.perf_counter, n: int = 2048, reps: int = 5) -> float:
    a = torch.randn(n, n, device=device)
    b = torch.randn(n, n, device=device)
    a @ b
    best = float("inf")
    for _ in range(reps):
        t0 = clock()
        a @ b
        if device == "cuda":
            torch.cuda.synchronize()
        best = min(best, clock() - t0)
    return 2 * n**3 / best


def backbone_flops(B: int, S: int, d: int, ff: int, layers: int) -> float:
    per_layer = 2 * B * S * (4 * d * d + 2 * d * ff) + 2 * 2 * B * S * S * d  # projections + FF, QK^T and AV
    return layers * per_layer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 32])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--frames", type=int, default=196)
    ap.add_argument("--small", action="store_true", help="width 128, 4 layers (a quick smoke run)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    dev = args.device
    size = dict(latent_dim=128, num_layers=4, ff_size=256) if args.small else dict(latent_dim=512, num_layers=8, ff_size=1024)
    model = MDM(text_dim=512, num_heads=4, dropout=0.1, **size).to(dev).eval()
    spec = model.backbone_spec()
    d, L, T = spec.width, spec.num_blocks, args.frames
    register_adapter("empty", CaKeyConfig, EmptyAdapter)
    vit = VoxelViT().to(dev).eval()

    clock = time.perf_counter if dev == "cuda" or args.threads > 1 else time.thread_time
    peak = matmul_peak(dev, clock)
    clock_name = "wall clock" if dev == "cuda" or args.threads > 1 else "thread CPU time"
    print(f"# {'MDM size' if not args.small else 'small MDM'}: width {d}, {L} layers, {T + 1} tokens, {dev}, "
          f"{args.threads} thread(s), fp32, inference_mode, {clock_name}; matmul peak {peak / 1e9:.1f} GFLOP/s")
    print("| B | configuration | ms / call (min) | vs bare | vs CaKey | adapter layers ms | adapter layers / bare |")
    print("|---|---|---|---|---|---|---|")
    for B in args.batches:
        x = torch.randn(B, T, 263, device=dev)
        run_t = DiffusionSchedule(1000).respace(50).timestep_map  # a 50-step DDIM run's timesteps
        t = torch.full((B,), int(run_t[25]), device=dev)
        c = torch.randn(B, 512, device=dev)
        key = torch.zeros(B, T, dtype=torch.bool, device=dev)
        key[:, ::20] = True
        key[:, -1] = True
        pad = torch.zeros(B, T, dtype=torch.bool, device=dev)
        with torch.inference_mode():
            scene = vit((torch.rand(B, 1, 24, 24, 24, device=dev) > 0.7).float())  # encoded once, cached

        # one model copy per configuration (a backbone carries one handle), same weights
        configs = {
            "bare backbone": ({}, {}),
            "empty adapter (hook dispatch)": ({"empty": CaKeyConfig()}, dict(key_mask=key)),
            "CaKey (sparse, s_k=20)": ({"cakey": CaKeyConfig()}, dict(key_mask=key)),
            "CaKey (sparse, s_k=20), uncached": ({"cakey": CaKeyConfig()}, dict(key_mask=key)),
            "CaKey, no keyframes": ({"cakey": CaKeyConfig()}, dict(key_mask=torch.zeros_like(key))),
            "CaKey hidden=d/2 (sparse)": ({"cakey": CaKeyConfig(hidden=d // 2)}, dict(key_mask=key)),
            "CaKey hidden=d/4 (sparse)": ({"cakey": CaKeyConfig(hidden=d // 4)}, dict(key_mask=key)),
            "CaKey dense (ablation)": ({"cakey": CaKeyConfig(sparse=False)}, dict(key_mask=key)),
            "CaKey + SceneCo (cached scene)": ({"cakey": CaKeyConfig(), "sceneco": SceneCoConfig(scene_dim=d, num_patches=64)}, dict(key_mask=key, scene=scene)),
            "CaKey + SceneCo attn_dim=d/2": (
                {"cakey": CaKeyConfig(), "sceneco": SceneCoConfig(scene_dim=d, num_patches=64, attn_dim=d // 2)}, dict(key_mask=key, scene=scene)
            ),
        }
        runs = {}
        in_layers: dict[str, list[float]] = {k: [0.0] for k in configs}  # adapter-layer time of the current call
        scopes = contextlib.ExitStack()  # one sampling run's static cache per handle, for all rounds
        for label, (kinds, ctx) in configs.items():
            m = copy.deepcopy(model)
            h = inject(m, spec, kinds) if kinds else None
            if h is not None and "cakey" in h.layers:
                with torch.no_grad():  # a trained CaKey (its last layer starts at zero): all of its work runs
                    for layer in h.layers["cakey"]:
                        layer.modulator[-1].weight.normal_(0, 0.02)
            if h is not None and not label.endswith("uncached"):
                scopes.enter_context(h.static_cache(timesteps=run_t))
            runs[label] = (m, h, ctx)
            for layer in [] if h is None else [l for ls in h.layers.values() for l in ls]:
                # time each adapter layer's own work inside the call: robust to a noisy machine
                start = {}
                layer.register_forward_pre_hook(lambda mod, a, start=start: start.__setitem__("t", clock()))
                layer.register_forward_hook(
                    lambda mod, a, o, start=start, acc=in_layers[label]: acc.__setitem__(0, acc[0] + clock() - start["t"])
                )

        def call(label: str) -> float:
            m, h, ctx = runs[label]
            in_layers[label][0] = 0.0
            t0 = clock()
            if h is None:
                m(x, t, c, pad_mask=pad)
            else:
                with h.conditions(t=t, keyframes=x, pad_mask=pad, **ctx):
                    m(x, t, c, pad_mask=pad)
            if dev == "cuda":
                torch.cuda.synchronize()
            return clock() - t0

        reps = args.reps if B > 4 else 6 * args.reps
        times: dict[str, list[float]] = {k: [] for k in configs}
        layer_times: dict[str, list[float]] = {k: [] for k in configs}
        with torch.inference_mode():
            for rep in range(reps + 1):  # round 0 is warm-up; rows interleaved every round
                for label in configs:
                    dt = call(label)
                    if rep:
                        times[label].append(dt)
                        layer_times[label].append(in_layers[label][0])
        scopes.close()
        # the minimum over rounds: on a shared machine, the least-disturbed run of each row
        med = {k: min(v) for k, v in times.items()}
        base, ck = med["bare backbone"], med["CaKey (sparse, s_k=20)"]
        for label, m in med.items():
            vs_ck = f"{m / ck:.3f}" if label.startswith("CaKey +") or label.endswith("uncached") else ""
            lt = min(layer_times[label])
            print(f"| {B} | {label} | {m * 1e3:.1f} | {m / base:.3f} | {vs_ck} | {lt * 1e3:.1f} | {lt / base:.1%} |")
        fl = backbone_flops(B, T + 1, d, 2 * d, L)
        print(f"| {B} | bare: {fl / base / 1e9:.1f} GFLOP/s = {fl / base / peak:.0%} of matmul peak | | | | | |")


if __name__ == "__main__":
    main()
