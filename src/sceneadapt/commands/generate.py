"""``sceneadapt generate``: motion for a text, optionally in a scene, from saved models.

    sceneadapt generate --ckpt stage0.ckpt --text "a person walks in a circle" --seconds 6 --num 3 --out out/
    sceneadapt generate --ckpt stage0.ckpt --adapters stage2.safetensors --text "a person walks forward" \\
        --scene room.glb --start 0.5,-1.0,1.57 --ws 0.5 --wt 2.5 --out out/

Needs no dataset: the normalisation statistics travel in the checkpoint. ``--seconds`` longer than
the model's trained maximum (196 frames = 9.8 s at 20 fps) is an error, not a silent clamp. Per
sample it writes ``<stem>_joints.npy`` (T, 22, 3) (world frame when a scene is given),
``<stem>_features.npy`` (T, 263) (de-normalised, canonical frame) and ``<stem>.mp4`` / ``.gif``, and
prints where; with a scene it prints CFR/MMP/JCR of each sample against it. ``--optimise-noise`` draws
each sample by diffusion noise optimisation against the scene (any stage's model) and writes the
per-iteration losses to ``noise_opt_log.json`` beside the samples. Unless told otherwise it samples with the
sampler quality table's choice, the fewest steps that match the paper's DDIM 50 (``--steps auto``;
:mod:`sceneadapt.diffusion.sampler_quality`); ``--paper-sampling`` gives the paper's. ``samples.json`` records the
sampler, steps and spacing used.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import torch

from sceneadapt.checks import check_device, check_finite
from sceneadapt.diffusion import SAMPLERS, SPACINGS
from sceneadapt.diffusion.noise_opt import NoiseOptConfig
from sceneadapt.diffusion.sampler_names import check_steps
from sceneadapt.diffusion.sampler_quality import resolve_sampling
from sceneadapt.diffusion.samplers import SamplingOptions
from sceneadapt.errors import InputError
from sceneadapt.io import atomic_write, check_output_dir, save_npy, staged_output
from sceneadapt.limits import check_limit
from sceneadapt.motion.warp import KEYFRAME_WARPS
from sceneadapt.pipeline import (
    build_model,
    check_frames,
    joint_features,
    keyframe_conditions,
    model_guidance,
    optimised_motion,
    sample_motion,
    sample_seeds,
)
from sceneadapt.precision import add_precision_argument, resolve_precision, sampling_record
from sceneadapt.scene.files import scene_grids


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ckpt", required=True, help="Stage 0 checkpoint (TextToMotion), or a Stage 1/2 Lightning checkpoint")
    p.add_argument("--text-encoder", default=None, help="text encoder replacing the checkpoint's (same width), "
                   "e.g. clip:/path/to/clip-vit-base-patch32 for an imported MDM")
    p.add_argument("--adapters", help="adapter file (.safetensors): Stage 1 (CaKey) or Stage 2 (CaKey + SceneCo + encoder)")
    p.add_argument("--text", default="", help="the caption (ignored by a Stage 1 inbetweening model)")
    p.add_argument("--prompts", help="text file, one caption per line, each optionally ending in '#<seconds>' "
                                     "(e.g. 'a person jumps#3.5'); --num samples of each")
    p.add_argument("--keyframes", help="joints .npy (T, 22, 3) whose frames become keyframes: inbetweening (Stage 1), "
                                        "imputation (Stage 0) or a goal pose (Stage 2)")
    p.add_argument("--key-frames", default="", help="comma-separated frame indices to keep (negative: from the end), "
                                                   "e.g. 0,-1 for start + goal pose; default: every --key-stride frames + the last")
    p.add_argument("--key-stride", type=int, default=20, help="keyframe stride s_k when --key-frames is not given")
    p.add_argument("--seconds", type=float, default=6.0, help="clip length (at most the trained maximum)")
    p.add_argument("--num", "--repetitions", dest="num", type=int, default=1, help="samples to draw per caption")
    p.add_argument("--guidance", "--wt", dest="wt", type=float, default=None,
                   help="text guidance w_t (default: the model's sampling.w_t, MDM's 2.5 unless its recipe says otherwise)")
    p.add_argument("--ws", type=float, default=None, help="scene guidance w_s with --scene (default: the model's sampling.w_s, "
                                                                 "which a Stage 2 adapter file records; 0.5)")
    p.add_argument("--scene", help="scene mesh (.obj/.ply/.glb/.off) or TRUMANS occupancy grid (.npy)")
    p.add_argument("--z-up", action="store_true", help="the scene mesh is Z-up")
    p.add_argument("--start", default="0,0,0", help="start pose in the scene: x,z,heading (m, m, radians; 0 = facing +Z); "
                   "write --start=-1.2,0.3,2.0 when x is negative")
    p.add_argument("--steps", type=_steps_argument, default="auto",
                   help="respaced sampling steps (denoiser calls per sample), or auto (default): the fewest that the "
                        "sampler quality table says match the paper's DDIM 50 (docs/sampling.md, \"Defaults, and why\")")
    p.add_argument("--sampler", choices=SAMPLERS, default=None,
                   help="dpm++2m (second-order ODE solver), ddim (the paper's) or ddpm (ancestral); default the table's")
    p.add_argument("--spacing", choices=SPACINGS, default=None, help="where the respaced steps lie: uniform in t (MDM's), "
                   "quadratic, logsnr or karras (docs/sampling.md); default the table's")
    p.add_argument("--paper-sampling", action="store_true",
                   help="the paper's sampling: DDIM at 50 uniform steps, guidance at every step")
    p.add_argument("--quality-table", metavar="FILE", default=None,
                   help="sampler quality table the defaults come from (default: the packaged one, written by "
                        "benchmarks/bench_sampler_quality.py --write)")
    p.add_argument("--guidance-interval", type=float, nargs=2, metavar=("SIGMA_LO", "SIGMA_HI"),
                   help="guide only at steps whose sigma is in (lo, hi]; the text term alone elsewhere (fewer calls). "
                        "Default: the model's sampling.guidance_interval (the demo Stage 0 recipe's: all but the "
                        "pure-noise step, docs/sampling.md)")
    p.add_argument("--guide-every-step", action="store_true",
                   help="guidance at every step, whatever the model's sampling.guidance_interval (the paper's sampling)")
    p.add_argument("--keyframe-warp", choices=KEYFRAME_WARPS, default="none",
                   help="with --keyframes: warp every x0 prediction through the keyframes on the root channels "
                        "(root) or on all (all); none = the paper's sampling (docs/sampling.md)")
    p.add_argument("--free-start", action="store_true",
                   help="leave the first frame's root to the model instead of anchoring it at the start pose "
                        "(--start; the model's sampling.anchor_start otherwise, docs/sampling.md)")
    p.add_argument("--seed", type=int, default=0, help="sample i (sampleNN) draws its noise from its own stream seeded "
                   "seed + i, recorded in samples.json: --seed k --num 1 draws the sample recorded with seed k again")
    p.add_argument("--device", default="cpu", help="torch device to sample on (cpu, cuda, cuda:1, ...)")
    add_precision_argument(p)
    p.add_argument("--bf16", action="store_true", help=argparse.SUPPRESS)  # old spelling of --precision bf16
    p.add_argument("--video", choices=("mp4", "gif", "none"), default="mp4", help="a video per sample, or none")
    p.add_argument("--out", required=True, help="output folder")
    dno = p.add_argument_group("noise optimisation (DNO; docs/sampling.md, \"Noise optimisation (DNO)\")")
    dno.add_argument("--optimise-noise", action="store_true",
                     help="optimise each sample's starting noise against --scene's penetration (and --noise-opt-goal) "
                          "through a deterministic DDIM sampler, on any stage's model; writes noise_opt_log.json")
    for flag, field, kind, what in _NOISE_OPT_FLAGS:
        dno.add_argument(flag, dest=f"noise_opt_{field}", type=kind, default=None,
                         help=f"{what} (default {getattr(NoiseOptConfig(), field):g})")
    dno.add_argument("--noise-opt-goal", default=None, help="world x,z the final root should reach (with --noise-opt-goal-weight)")


_NOISE_OPT_FLAGS = (  # (flag, NoiseOptConfig field, type, help)
    ("--noise-opt-iterations", "iterations", int, "optimiser steps"),
    ("--noise-opt-lr", "lr", float, "Adam learning rate"),
    ("--noise-opt-warm-up", "warm_up", int, "linear learning-rate warm-up steps"),
    ("--noise-opt-steps", "ddim_steps", int, "DDIM steps of the sampler optimised through"),
    ("--noise-opt-margin", "margin", float, "metres: joints closer to the scene than this are penalised"),
    ("--noise-opt-decorrelation", "decorrelation_weight", float, "weight of the noise decorrelation penalty"),
    ("--noise-opt-goal-weight", "goal_weight", float, "weight of the final root's distance to --noise-opt-goal"),
    ("--noise-opt-start-weight", "start_weight", float, "weight of the noise's distance to its starting value"),
)


def _steps_argument(value: str) -> int | str:
    """``--steps``: ``auto`` or a whole number."""
    if value.strip().lower() == "auto":
        return "auto"
    try:
        return int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number of steps or auto, got {value!r}") from None


def noise_opt_config(args: argparse.Namespace) -> NoiseOptConfig | None:
    """The run's :class:`NoiseOptConfig` (None without ``--optimise-noise``); a bad value names its option."""
    given = {field: getattr(args, f"noise_opt_{field}", None) for _, field, _, _ in _NOISE_OPT_FLAGS}
    if not getattr(args, "optimise_noise", False):
        extra = [flag for flag, field, _, _ in _NOISE_OPT_FLAGS if given[field] is not None]
        if extra or getattr(args, "noise_opt_goal", None):
            raise InputError(extra[0] if extra else "--noise-opt-goal", "needs --optimise-noise")
        return None
    try:
        return NoiseOptConfig(**{k: v for k, v in given.items() if v is not None})
    except ValueError as e:
        flag = next(f for f, field, _, _ in _NOISE_OPT_FLAGS if str(e).startswith(f"{field} "))
        raise InputError(flag, str(e).split(" ", 1)[1]) from None


def _parse_start(s: str) -> tuple[float, float, float]:
    try:
        x, z, h = (float(v) for v in s.split(","))
    except ValueError:
        raise InputError("--start", f"expected x,z,heading (three numbers), got {s!r}") from None
    if not all(math.isfinite(v) for v in (x, z, h)):
        raise InputError("--start", f"values must be finite, got {s!r}")
    return x, z, h


def _build_model(args: argparse.Namespace):
    scene = bool(args.scene) and not getattr(args, "optimise_noise", False)  # DNO reads a scene with any stage
    return build_model(args.ckpt, args.adapters, text_encoder=getattr(args, "text_encoder", None), scene=scene)


def main(args: argparse.Namespace) -> int:
    from sceneadapt.stages import CondMDI, Inbetweening, SceneAware

    text = args.text.strip()
    if args.num < 1:
        raise InputError("--num", "must be >= 1")
    setting = resolve_sampling(args.steps, args.sampler, args.spacing, paper=args.paper_sampling, table=args.quality_table)
    if args.paper_sampling and args.guidance_interval is not None:
        raise InputError("--paper-sampling", "guides at every step: give it or --guidance-interval, not both")
    args.guide_every_step = args.guide_every_step or args.paper_sampling
    # the run's record (samples.json "args") names the setting used, whatever chose it
    args.sampler, args.spacing, args.steps = setting.sampler, setting.spacing, setting.steps
    for name in ("wt", "ws"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise InputError(f"--{name}", f"must be a finite number >= 0, got {v}")
    if args.guide_every_step and args.guidance_interval is not None:
        raise InputError("--guide-every-step", "give either --guidance-interval or --guide-every-step, not both")
    start = _parse_start(args.start)
    out = Path(args.out)
    if args.prompts and text:
        raise InputError("--prompts", "give either --text or --prompts, not both")
    jobs = read_prompts(args.prompts, args.seconds) if args.prompts else [(text, args.seconds)]
    noise_opt = noise_opt_config(args)
    goal = _parse_goal(args.noise_opt_goal) if noise_opt is not None and args.noise_opt_goal else None
    if noise_opt is not None and not args.scene and goal is None:
        raise InputError("--optimise-noise", "needs --scene (or --noise-opt-goal) to optimise towards")
    _check_args(args, out, len(jobs))
    if not text and not args.keyframes and not args.prompts:
        raise InputError("--text", "empty caption (describe the motion, or give --keyframes to a Stage 1 model)")
    model = _build_model(args).to(args.device)
    check_steps(args.steps, model.schedule.num_timesteps, "--paper-sampling" if args.paper_sampling else "--steps")
    # unset guidance settings are the model's recipe's (sampling.w_t / w_s / guidance_interval), as `predict` and the
    # observer checks sample it; the run's record (its "args") names the values used
    args.wt, args.ws, args.guidance_interval = model_guidance(
        model, args.wt, args.ws, None if args.guide_every_step else (args.guidance_interval or "model"))
    # Stage 1 and CondMDI read keyframes without text (the null text, as their evaluation rows sample)
    if not text and not args.prompts and not (args.keyframes and isinstance(model, (Inbetweening, CondMDI))):
        raise InputError("--text", "empty caption (pass a description of the motion)")
    if isinstance(model, Inbetweening) and not args.keyframes:
        raise InputError("--keyframes", "a Stage 1 (inbetweening) model needs keyframes (joints .npy)")
    scene = sdf = None
    if args.scene:
        if not isinstance(model, SceneAware) and noise_opt is None:
            raise InputError(args.scene, "a scene needs a Stage 2 model (--adapters with SceneCo), or --optimise-noise")
        scene, sdf = scene_grids(args.scene, z_up=args.z_up)
        _warn_if_blocked(sdf, start)
    precision = "bf16" if args.bf16 and args.precision is None else (args.precision or "auto")
    autocast_dtype = resolve_precision(precision, args.device)
    args.sampled_in = sampling_record(precision, autocast_dtype, args.device)  # samples.json's record of it
    samples = []  # (text, seed, features (T, 263), joints (T, 22, 3)) per sample
    logs = []  # per caption, the noise optimisation's per-iteration losses (each a list over its samples)
    for j, (caption, seconds) in enumerate(jobs):
        frames = check_frames(model, seconds)
        keys = _keyframes(args, model, frames) if args.keyframes else None
        seeds = sample_seeds(args.seed + j * args.num, args.num)  # sample i of the whole run: seed + i
        run = SamplingOptions(steps=args.steps, sampler=args.sampler, spacing=args.spacing, w_t=args.wt, w_s=args.ws,
                              guidance_interval=None if args.guidance_interval is None else tuple(args.guidance_interval),
                              keyframe_warp=args.keyframe_warp, anchor_start=False if args.free_start else None,
                              seed=seeds, autocast_dtype=autocast_dtype)
        if noise_opt is None:
            feats, joints = sample_motion(model, caption, frames, args.num, run, sdf=sdf, start=start, keys=keys)
        else:
            feats, joints, log = optimised_motion(model, caption, frames, args.num, run, noise_opt, sdf=sdf, start=start,
                                                  keys=keys, goal=goal)
            logs.append({"text": caption, "seeds": seeds, "iterations": log})
        samples += [(caption, seed, f, jt) for seed, f, jt in zip(seeds, feats.numpy(), joints.numpy())]
    with staged_output(out) as stage:  # the sample set appears whole or not at all
        summary = _write(out, samples, scene, sdf, args, stage=stage)
        if noise_opt is not None:
            with atomic_write(stage / "noise_opt_log.json", "w") as f:
                json.dump({"config": noise_opt.to_dict(), "captions": logs}, f)
            summary["noise_opt_log"] = str(out / "noise_opt_log.json")
    print(json.dumps(summary, indent=2))
    return 0


def _check_args(args: argparse.Namespace, out: Path, captions: int = 1) -> None:
    """Numbers, device and output folder, checked before a model is loaded (``captions`` × ``--num`` samples)."""
    check_finite("--seconds", args.seconds, positive=True)
    check_limit("--num", args.num * captions, "SCENEADAPT_MAX_SAMPLES")
    check_device(args.device)
    stems = [f"sample{i:02d}" for i in range(args.num * captions)]
    videos = [f"{s}.{args.video}" for s in stems] if args.video != "none" else []
    check_output_dir(out, [f"{s}_{k}.npy" for s in stems for k in ("joints", "features")] + videos
                     + ["samples.json", "results.npz"] + (["noise_opt_log.json"] if getattr(args, "optimise_noise", False) else []))


def _parse_goal(s: str) -> tuple[float, float]:
    try:
        x, z = (float(v) for v in s.split(","))
    except ValueError:
        raise InputError("--noise-opt-goal", f"expected x,z (two numbers), got {s!r}") from None
    if not (math.isfinite(x) and math.isfinite(z)):
        raise InputError("--noise-opt-goal", f"values must be finite, got {s!r}")
    return x, z


def _keyframes(args: argparse.Namespace, model, frames: int) -> dict[str, torch.Tensor]:
    """``--keyframes`` joints -> normalised features ``(num, frames, 263)`` at the chosen frames and the key mask."""
    from sceneadapt.io import load_npy

    joints = load_npy(args.keyframes, shape=(None, 22, 3), finite=True, dtype_kind="f")
    feats = joint_features(model, joints, args.keyframes)
    n = min(len(feats), frames)
    if args.key_frames.strip():
        try:
            idx = [int(v) for v in args.key_frames.split(",")]
        except ValueError:
            raise InputError("--key-frames", f"expected comma-separated integers, got {args.key_frames!r}") from None
    else:
        if args.key_stride < 1:
            raise InputError("--key-stride", f"must be >= 1, got {args.key_stride}")
        idx = list(range(0, n, args.key_stride)) + [n - 1]
    idx = sorted({i + n if i < 0 else i for i in idx})
    if not idx or idx[0] < 0 or idx[-1] >= n:
        raise InputError("--key-frames", f"indices must lie within the {n} frames the keyframe clip and --seconds share")
    return keyframe_conditions(model, feats[idx], idx, frames, args.num, "--key-frames")


def _warn_if_blocked(sdf, start) -> None:
    pelvis = torch.tensor([[start[0], 0.9, start[1]]], dtype=torch.float32)
    d = float(sdf.query(pelvis.to(sdf.device))[0])
    if d < 0.3:
        print(f"sceneadapt generate: warning: the start position ({start[0]:.2f}, {start[1]:.2f}) is "
              f"{'inside an obstacle' if d < 0 else 'close to an obstacle'} (clearance {d:.2f} m at pelvis height)", file=sys.stderr)


def _write(out: Path, samples: list, scene, sdf, args, stage: Path | None = None) -> dict:
    """Per sample ``sampleNN_{joints,features}.npy`` (+ video), ``samples.json`` and the ``results.npz`` bundle,
    written into ``stage`` (the staging folder of :func:`~sceneadapt.io.staged_output`); rows name their final place."""
    from sceneadapt.export.bundle import write_bundle
    from sceneadapt.export.scene_geometry import colliding_joints
    from sceneadapt.export.video import to_video

    dest = out if stage is None else stage  # files go to the staging folder; rows name their final place
    dest.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, (text, seed, feats, joints) in enumerate(samples):
        stem = f"sample{i:02d}"
        row = {"text": text, "seed": seed, "joints": str(out / f"{stem}_joints.npy"),
               "features": str(out / f"{stem}_features.npy")}
        save_npy(dest / f"{stem}_joints.npy", joints.astype(np.float32))
        save_npy(dest / f"{stem}_features.npy", feats.astype(np.float32))
        colliding = None
        if sdf is not None:
            from sceneadapt.metrics.scene import scene_metrics_per_clip

            clip = torch.from_numpy(joints[None])
            row.update({k: float(v) for k, v in scene_metrics_per_clip(clip, sdf).items()})
            colliding = colliding_joints(joints, sdf)  # (T, 22): the joints drawn red
            print(f"sample {i}: CFR {row['cfr']:.3f}  MMP {row['mmp']:.3f} m  JCR {row['jcr']:.3f}")
        if args.video != "none":
            to_video(joints, dest / f"{stem}.{args.video}", scene=scene, colliding=colliding, title=text[:40])
            row["video"] = str(out / f"{stem}.{args.video}")
        rows.append(row)
    write_bundle(dest / "results.npz", [s[3] for s in samples], [s[2] for s in samples], [s[0] for s in samples],
                 [s[1] for s in samples])
    with atomic_write(dest / "samples.json", "w") as f:
        json.dump({"args": {k: v for k, v in vars(args).items()}, "samples": rows}, f, indent=2)
    return {"out": str(out), "bundle": str(out / "results.npz"), "samples": rows}


def read_prompts(path: str | os.PathLike, default_seconds: float) -> list[tuple[str, float]]:
    """``[(caption, seconds), ...]`` from a prompt file; a bad line raises :class:`InputError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "prompt file not found")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, f"not a readable UTF-8 text file ({e})") from None
    prompts = []
    for n, line in enumerate(lines, 1):
        stripped = line.strip()
        if not stripped:
            continue
        caption, sep, tail = stripped.rpartition("#")
        caption = caption.strip() if sep else stripped
        seconds = default_seconds
        if sep:
            try:
                seconds = float(tail)
            except ValueError:
                raise InputError(f"{path}:{n}", f"'#{tail}' is not a length in seconds") from None
            if not (math.isfinite(seconds) and seconds > 0):
                raise InputError(f"{path}:{n}", f"length must be a positive number of seconds, got {tail!r}")
        if not caption:
            raise InputError(f"{path}:{n}", "empty caption")
        prompts.append((caption, seconds))
    if not prompts:
        raise InputError(path, "holds no captions")
    return prompts
