"""Does a Stage 2 model read the room on the clips it was trained for? Held-out scene clips whose straight
start->goal line passes through geometry and whose real path detours, sampled with their own first and
last frames as keyframes and no text (diagnostic; no timing).

    .venv/bin/python benchmarks/bench_scene_reading.py --adapters runs/demo/stage2_sceneco/checkpoints/adapters-last.safetensors

Two tables. **Detours**: the share of samples whose pelvis leaves the start->goal chord by more than
0.35 m, the mean of that largest deviation, and the share of frames whose pelvis comes within 0.15 m
of the room's geometry (real motion: 0), for the clip's own grid at w_s = 1 and 2, an empty grid, and
w_s = 0 (no scene). **Attention**: per SceneCo layer and noise level, the entropy of each frame's
attention over the patch tokens (uniform: ln P) and the mass on the patch column under the frame's
true root (uniform: ny / P), from one denoiser call on the same clips. The clips come from the val split
(held-out rooms in the embedded world): tune on these, never on test.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np
import torch
from bench_world import clearance_maps

import sceneadapt.adapters.sceneco as sceneco_module
from sceneadapt.datamodules import TrumansDataModule
from sceneadapt.datamodules.synthetic.layout import line_blocked
from sceneadapt.motion import joints_from_features
from sceneadapt.scene import to_world
from sceneadapt.stages.scene_aware import SceneAware
from sceneadapt.stages.common import Conditions
from sceneadapt.diffusion.samplers import SamplingOptions

DETOUR_M = 0.35
NEAR_M = 0.15


def chord_deviation(root_xz: np.ndarray) -> float:
    """The largest distance (m) of ``root_xz (T, 2)`` from its own first->last chord."""
    chord = root_xz[-1] - root_xz[0]
    u = chord / max(float(np.linalg.norm(chord)), 1e-9)
    rel = root_xz - root_xz[0]
    return float(np.abs(rel[:, 0] * u[1] - rel[:, 1] * u[0]).max())


def detour_clips(ds, dm, cmaps, num: int) -> list[dict]:
    """Up to ``num`` clips (chord >= 1.5 m through geometry, real path deviating > DETOUR_M)."""
    out = []
    for i in range(len(ds)):
        item = ds[i]
        canon = joints_from_features(dm.normalizer.denormalize(item["motion"]), abs_root=True).double()
        c = canon[:, 0].numpy()[:, [0, 2]]
        w = to_world(canon, item["start_xz"].double(), item["start_heading"].double())[:, 0].numpy()[:, [0, 2]]
        if (np.linalg.norm(c[-1] - c[0]) >= 1.5 and chord_deviation(c) > DETOUR_M
                and line_blocked(cmaps[item["scene_name"]], w[0], w[-1], 0.02)):
            out.append(item)
        if len(out) == num:
            break
    return out


def detour_row(joints: torch.Tensor, clips: list[dict], cmaps) -> tuple[float, float, float]:
    """(share deviating > DETOUR_M, mean largest deviation, share of frames within NEAR_M of geometry)."""
    devs, near = [], []
    for b, item in enumerate(clips):
        devs.append(chord_deviation(joints[b, :, 0].numpy()[:, [0, 2]]))
        w = to_world(joints[b], item["start_xz"].double(), item["start_heading"].double())[:, 0].numpy()[:, [0, 2]]
        near.append(float((cmaps[item["scene_name"]].at(w) < NEAR_M).mean()))
    d = np.array(devs)
    return float((d > DETOUR_M).mean()), float(d.mean()), float(np.mean(near))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--adapters", required=True, help="a Stage 2 adapter file")
    ap.add_argument("--stage0", default="runs/demo/stage0/checkpoints/last.ckpt")
    ap.add_argument("--world", default="data/world")
    ap.add_argument("--num", type=int, default=32)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(2)
    trumans = Path(args.world) / "trumans"
    model = SceneAware.from_adapter_file(args.stage0, args.adapters).float()
    ext = model.grid_spec.flat_extent()
    cmaps = clearance_maps(trumans, np.load(trumans / "scene_list.npy"))
    with tempfile.TemporaryDirectory() as cache:
        dm = TrumansDataModule(str(trumans), clip_frames=args.frames, max_frames=args.frames, cache_dir=cache,
                               grid_extent=ext, clip_stride=args.frames // 2)
        clips = detour_clips(dm.dataset("val"), dm, cmaps, args.num)
        feats = torch.stack([dm.normalizer.denormalize(c["motion"]) for c in clips]).float()
    x0 = (feats - model.mean.cpu()) / model.std.cpu()
    B, T = x0.shape[:2]
    keys, mask = torch.zeros_like(x0), torch.zeros(B, T, dtype=torch.bool)
    keys[:, [0, -1]], mask[:, [0, -1]] = x0[:, [0, -1]], True
    grids = torch.stack([c["scene"] for c in clips])
    print(f"{args.adapters}: {B} val clips (chord >= 1.5 m through geometry, real path deviating > {DETOUR_M} m), "
          f"{T} frames, first and last frames keyed, no text, 10 DPM++ steps")

    def sample(g: torch.Tensor, w_s: float) -> torch.Tensor:
        with torch.inference_mode():
            x = model.sample(Conditions(text_emb=torch.zeros(B, model.text_dim), scene=g, keyframes=keys, key_mask=mask), [T] * B, SamplingOptions(w_t=0.0, w_s=w_s, seed=args.seed, steps=10, sampler="dpm++2m", spacing="karras", keyframe_warp="root", guidance_interval=(0.0, 100.0), progress=False))
            return model.to_joints(x).cpu().double()

    real = torch.stack([joints_from_features(f, abs_root=True) for f in feats]).double()
    rows = [("real motion", real), ("own grid, w_s = 1", sample(grids, 1.0)), ("own grid, w_s = 2", sample(grids, 2.0)),
            ("empty grid, w_s = 1", sample(torch.zeros_like(grids), 1.0)), ("no scene (w_s = 0)", sample(grids, 0.0))]
    print(f"\n| sampling | deviating > {DETOUR_M} m | mean largest deviation (m) | frames within {NEAR_M} m of geometry |")
    print("|---|:-:|:-:|:-:|")
    for name, j in rows:
        share, dev, near = detour_row(j, clips, cmaps)
        print(f"| {name} | {share:.2f} | {dev:.2f} | {near:.3f} |")

    cfg = next(m for m in model.modules() if isinstance(m, sceneco_module.SceneCoAdapter)).config
    if cfg.scene_tokens != "patch" or cfg.patch_layout is None:
        return
    nx, ny, nz = cfg.patch_layout["patches"]
    (xlo, xhi), _, (zlo, zhi) = cfg.patch_layout["extent"]
    root = real[..., 0, :].float()
    pi = ((root[..., 0] - xlo) / (xhi - xlo) * nx).long().clamp(0, nx - 1)
    pk = ((root[..., 2] - zlo) / (zhi - zlo) * nz).long().clamp(0, nz - 1)
    layers = [m for m in model.modules() if isinstance(m, sceneco_module.SceneCoAdapter)]
    recorded: list[torch.Tensor] = []
    hooks = [m.register_forward_pre_hook(lambda mod, a: recorded.append(mod.attention_weights(*a))) for m in layers]
    print(f"\n| t | layer | attention entropy (uniform {math.log(nx * ny * nz):.2f}) | mass on the root's patch column "
          f"(uniform {ny / (nx * ny * nz):.3f}) |")
    print("|---|---|:-:|:-:|")
    try:
        for t in (5, 20, 35, 45):
            recorded.clear()
            tt = torch.full((B,), t)
            x_t = model.schedule.q_sample(x0, tt, torch.randn(x0.shape, generator=torch.Generator().manual_seed(args.seed)))
            with torch.no_grad():
                model.adapted_call(x_t, tt, torch.zeros(B, model.text_dim), True, torch.zeros(B, T, dtype=torch.bool),
                                   scene=model.encode_scene(grids), has_scene=torch.ones(B, dtype=torch.bool),
                                   keyframes=keys, key_mask=mask)
            for li, w in enumerate(recorded):
                entropy = float(-(w.clamp_min(1e-12).log() * w).sum(-1).mean())
                cols = w.reshape(B, w.shape[1], T, nx, ny, nz)
                own = cols[torch.arange(B)[:, None], :, torch.arange(T)[None], pi, :, pk].sum(-1).mean()
                print(f"| {t} | {li} | {entropy:.2f} | {float(own):.3f} |")
    finally:
        for hk in hooks:
            hk.remove()


if __name__ == "__main__":
    main()
