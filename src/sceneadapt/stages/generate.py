"""``sceneadapt generate``: motion for a text, optionally in a scene, from saved models.

    sceneadapt generate --ckpt stage0.ckpt --text "a person walks in a circle" --seconds 6 --num 3 --out out/
    sceneadapt generate --ckpt stage0.ckpt --adapters stage2.safetensors --text "a person walks forward" \\
        --scene room.glb --start 0.5,-1.0,1.57 --ws 0.5 --wt 2.5 --out out/

Needs no dataset: the normalisation statistics travel in the checkpoint. ``--seconds`` longer than
the model's trained maximum (196 frames = 9.8 s at 20 fps) is an error, not a silent clamp. Per
sample it writes ``<stem>_joints.npy`` (T, 22, 3) (world frame when a scene is given),
``<stem>_features.npy`` (T, 263) (de-normalised, canonical frame) and ``<stem>.mp4`` / ``.gif``, and
prints where; with a scene it prints CFR/MMP/JCR of each sample against it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

from sceneadapt.diffusion import SAMPLERS
from sceneadapt.errors import InputError
from sceneadapt.checks import check_device, check_finite
from sceneadapt.io import atomic_write, check_output_dir, save_npy, staged_output
from sceneadapt.limits import check_limit
from sceneadapt.precision import add_precision_argument, resolve_precision


MAX_KEYFRAME_REACH = 1000.0  # metres from the origin: any room, any walk; beyond it the file is not metres


def generate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ckpt", required=True, help="Stage 0 checkpoint (TextToMotion), or a Stage 1/2 Lightning checkpoint")
    p.add_argument("--adapters", help="adapter file (.safetensors): Stage 1 (CaKey) or Stage 2 (CaKey + SceneCo + encoder)")
    p.add_argument("--text", default="", help="the caption (ignored by a Stage 1 inbetweening model)")
    p.add_argument("--keyframes", help="joints .npy (T, 22, 3) whose frames become keyframes: inbetweening (Stage 1), "
                                        "imputation (Stage 0) or a goal pose (Stage 2)")
    p.add_argument("--key-frames", default="", help="comma-separated frame indices to keep (negative: from the end), "
                                                   "e.g. 0,-1 for start + goal pose; default: every --key-stride frames + the last")
    p.add_argument("--key-stride", type=int, default=20, help="keyframe stride s_k when --key-frames is not given")
    p.add_argument("--seconds", type=float, default=6.0, help="clip length (at most the trained maximum)")
    p.add_argument("--num", type=int, default=1, help="samples to draw")
    p.add_argument("--guidance", "--wt", dest="wt", type=float, default=2.5, help="text guidance w_t")
    p.add_argument("--ws", type=float, default=0.5, help="scene guidance w_s (with --scene)")
    p.add_argument("--scene", help="scene mesh (.obj/.ply/.glb/.off) or TRUMANS occupancy grid (.npy)")
    p.add_argument("--z-up", action="store_true", help="the scene mesh is Z-up")
    p.add_argument("--start", default="0,0,0", help="start pose in the scene: x,z,heading (m, m, radians; 0 = facing +Z); "
                   "write --start=-1.2,0.3,2.0 when x is negative")
    p.add_argument("--steps", type=int, default=20, help="respaced sampling steps (denoiser calls per sample)")
    p.add_argument("--sampler", choices=SAMPLERS, default="dpm++2m",
                   help="dpm++2m (default: second-order ODE solver, 20 steps), ddim (the paper's, 50 steps) or ddpm")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    add_precision_argument(p)
    p.add_argument("--bf16", action="store_true", help=argparse.SUPPRESS)  # old spelling of --precision bf16
    p.add_argument("--video", choices=("mp4", "gif", "none"), default="mp4")
    p.add_argument("--out", required=True, help="output folder")


def _parse_start(s: str) -> tuple[float, float, float]:
    try:
        x, z, h = (float(v) for v in s.split(","))
    except ValueError:
        raise InputError("--start", f"expected x,z,heading (three numbers), got {s!r}") from None
    if not all(math.isfinite(v) for v in (x, z, h)):
        raise InputError("--start", f"values must be finite, got {s!r}")
    return x, z, h


def load_world_scene(path: str | Path, z_up: bool = False):
    """A scene file -> (OccupancyGrid, SDFGrid): a mesh is voxelised at 2 cm (space beyond its bounds is
    free), a .npy is a TRUMANS ``Scene/`` grid (beyond its x/z faces is solid, as TRUMANS' loader has it)."""
    from sceneadapt.scene import OccupancyGrid, SDFGrid, voxelize

    path = Path(path)
    if not path.exists():
        raise InputError(path, "scene file not found")
    if path.suffix.lower() == ".npy":
        grid = OccupancyGrid.load(path)
        return grid, SDFGrid.from_occupancy(grid, "solid")
    from sceneadapt.scene import load_scene

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            grid = voxelize(load_scene(path, z_up=z_up), voxel=0.02)
        for w in caught:  # an open or one-sided mesh is usable (its surface layer): say so in one line
            print(f"sceneadapt generate: warning: {path}: {w.message}", file=sys.stderr)
    except InputError as e:  # voxelize sees parts, not the file: name the file
        if e.where != "<scene>":
            raise
        raise InputError(path, e.fault) from None
    return grid, SDFGrid.from_occupancy(grid)


def _build_model(args: argparse.Namespace):
    from sceneadapt.stages import Inbetweening, SceneAware, TextToMotion, load_stage
    from sceneadapt.stages.common import read_checkpoint

    if args.adapters is None:
        return load_stage(args.ckpt)
    from sceneadapt.adapters import read_adapter_config

    kinds = read_adapter_config(args.adapters)["kinds"]
    hp = read_checkpoint(args.ckpt)["hyper_parameters"]
    if "base_ckpt" in hp:
        raise InputError(args.ckpt, "with --adapters, --ckpt must be the Stage 0 checkpoint the adapters were trained on")
    if "sceneco" in kinds:
        return SceneAware.from_adapter_file(args.ckpt, args.adapters)
    if args.scene:
        raise InputError(args.adapters, f"holds only {kinds}: a scene needs a Stage 2 adapter file (with SceneCo)")
    return Inbetweening.from_adapter_file(args.ckpt, args.adapters)


def generate_main(args: argparse.Namespace) -> int:
    from sceneadapt.stages import Inbetweening, SceneAware, TextToMotion

    text = args.text.strip()
    if args.num < 1 or args.steps < 1:
        raise InputError("--num/--steps", "must be >= 1")
    for name in ("wt", "ws"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v >= 0):
            raise InputError(f"--{name}", f"must be a finite number >= 0, got {v}")
    start = _parse_start(args.start)
    out = Path(args.out)
    _check_args(args, out)
    if not text and not args.keyframes:
        raise InputError("--text", "empty caption (describe the motion, or give --keyframes to a Stage 1 model)")
    model = _build_model(args).to(args.device)
    if not text and not isinstance(model, Inbetweening):
        raise InputError("--text", "empty caption (pass a description of the motion)")
    frames = int(round(args.seconds * model.fps))
    if frames < 1 or frames > model.max_frames:
        raise InputError("--seconds", f"{args.seconds} s = {frames} frames; this model generates 1..{model.max_frames} "
                                      f"frames ({model.max_frames / model.fps:.1f} s at {model.fps:g} fps)")
    keys = _keyframes(args, model, frames) if args.keyframes else None
    scene = sdf = None
    if args.scene:
        if not isinstance(model, SceneAware):
            raise InputError(args.scene, "a scene needs a Stage 2 model (--adapters with SceneCo)")
        scene, sdf = load_world_scene(args.scene, z_up=args.z_up)
        _warn_if_blocked(sdf, start)
    emb = model.encode_text([text] * args.num)
    lengths = [frames] * args.num
    precision = "bf16" if args.bf16 and args.precision is None else (args.precision or "auto")
    common = dict(steps=args.steps, sampler=args.sampler, seed=args.seed, progress=True,
                  autocast_dtype=resolve_precision(precision, args.device))
    if isinstance(model, SceneAware):
        local = None
        if sdf is not None:  # the grid the model's scene encoder was trained on (extent, occupancy rule)
            local = model.grid_spec.grid(sdf, torch.tensor([start[0], start[1]]), torch.tensor(start[2]))[None, None]
            local = local.repeat(args.num, 1, 1, 1, 1)
        x = model.sample_scene(emb, lengths, local, w_t=args.wt, w_s=args.ws, **(keys or {}), **common)
    elif isinstance(model, TextToMotion):  # with keyframes: MDM's imputation baseline
        x = model.sample_from_embeddings(emb, lengths, guidance=args.wt, **(keys or {}), **common)
    elif keys is not None:
        x = model.sample_inbetween(keys["keyframes"], keys["key_mask"], lengths, **common)
    else:
        raise InputError(args.adapters, "a Stage 1 (inbetweening) model needs --keyframes")
    feats = model.denormalize(x).cpu()
    joints = model.to_joints(x).cpu()
    if args.scene:
        from sceneadapt.scene import to_world

        joints = to_world(joints.double(), torch.tensor([start[0], start[1]], dtype=torch.float64), torch.tensor(start[2], dtype=torch.float64)).float()
    with staged_output(out) as stage:  # the sample set appears whole or not at all
        summary = _write(out, text, feats.numpy(), joints.numpy(), scene, sdf, args, stage=stage)
    print(json.dumps(summary, indent=2))
    return 0


def _check_args(args: argparse.Namespace, out: Path) -> None:
    """Numbers, device and output folder, checked before a model is loaded."""
    check_finite("--seconds", args.seconds, positive=True)
    check_limit("--num", args.num, "SCENEADAPT_MAX_SAMPLES")
    check_device(args.device)
    stems = [f"sample{i:02d}" for i in range(args.num)]
    videos = [f"{s}.{args.video}" for s in stems] if args.video != "none" else []
    check_output_dir(out, [f"{s}_{k}.npy" for s in stems for k in ("joints", "features")] + videos + ["samples.json"])


def _keyframes(args: argparse.Namespace, model, frames: int) -> dict[str, torch.Tensor]:
    """``--keyframes`` joints -> normalised global-root features ``(num, frames, 263)`` and the key mask."""
    from sceneadapt.io import load_npy
    from sceneadapt.motion import features_from_joints, to_abs_root

    joints = load_npy(args.keyframes, shape=(None, 22, 3), finite=True, dtype_kind="f")
    reach = float(np.abs(joints).max()) if joints.size else 0.0
    if reach > MAX_KEYFRAME_REACH:  # finite but absurd (a unit or scale slip): features would overflow
        raise InputError(args.keyframes, f"a joint lies {reach:.3g} m from the origin; keyframes are joints in metres "
                                         f"(at most {MAX_KEYFRAME_REACH:g} m away)")
    feats = features_from_joints(np.asarray(joints, np.float32), where=args.keyframes)
    if model.abs_root:
        feats = to_abs_root(feats)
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
    values = torch.zeros(1, frames, 263)
    values[0, :n] = torch.from_numpy(feats[:n])
    values = (values - model.mean.cpu()) / model.std.cpu()
    mask = torch.zeros(1, frames, dtype=torch.bool)
    mask[0, idx] = True
    values = values.masked_fill(~mask[..., None], 0.0)
    num = args.num
    return {"keyframes": values.repeat(num, 1, 1).to(model.device), "key_mask": mask.repeat(num, 1).to(model.device)}


def _warn_if_blocked(sdf, start) -> None:
    pelvis = torch.tensor([[start[0], 0.9, start[1]]], dtype=torch.float32)
    d = float(sdf.query(pelvis.to(sdf.device))[0])
    if d < 0.3:
        print(f"sceneadapt generate: warning: the start position ({start[0]:.2f}, {start[1]:.2f}) is "
              f"{'inside an obstacle' if d < 0 else 'close to an obstacle'} (clearance {d:.2f} m at pelvis height)", file=sys.stderr)


def _write(out: Path, text: str, feats: np.ndarray, joints: np.ndarray, scene, sdf, args, stage: Path | None = None) -> dict:
    from sceneadapt.export.scene_geometry import colliding_joints
    from sceneadapt.export.video import to_video

    dest = out if stage is None else stage  # files go to the staging folder; rows name their final place
    dest.mkdir(parents=True, exist_ok=True)
    rows = []
    for i in range(feats.shape[0]):
        stem = f"sample{i:02d}"
        row = {"text": text, "joints": str(out / f"{stem}_joints.npy"), "features": str(out / f"{stem}_features.npy")}
        save_npy(dest / f"{stem}_joints.npy", joints[i].astype(np.float32))
        save_npy(dest / f"{stem}_features.npy", feats[i].astype(np.float32))
        colliding = None
        if sdf is not None:
            from sceneadapt.metrics.scene import scene_metrics_per_clip

            clip = torch.from_numpy(joints[i : i + 1])
            row.update({k: float(v) for k, v in scene_metrics_per_clip(clip, sdf).items()})
            colliding = colliding_joints(joints[i], sdf)  # (T, 22): the joints drawn red
            print(f"sample {i}: CFR {row['cfr']:.3f}  MMP {row['mmp']:.3f} m  JCR {row['jcr']:.3f}")
        if args.video != "none":
            to_video(joints[i], dest / f"{stem}.{args.video}", scene=scene, colliding=colliding, title=text[:40])
            row["video"] = str(out / f"{stem}.{args.video}")
        rows.append(row)
    with atomic_write(dest / "samples.json", "w") as f:
        json.dump({"args": {k: v for k, v in vars(args).items()}, "samples": rows}, f, indent=2)
    return {"out": str(out), "samples": rows}
