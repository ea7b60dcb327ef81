"""``sceneadapt export INPUT --to bvh|glb|mp4|gif|npy``: any saved motion to another format.

    sceneadapt export out/sample00_joints.npy --to bvh                  # -> out/sample00.bvh
    sceneadapt export out/sample00_joints.npy --to glb --scene room.glb # skeleton + scene mesh
    sceneadapt export out/sample00_joints.npy --to mp4 --scene room.glb # colliding joints in red
    sceneadapt export data/new_joint_vecs/012314.npy --to gif --root rel
    sceneadapt export mocap.bvh --to npy                                 # T2M joints (T, 22, 3)

INPUT is a ``.npy`` of joints (T, 22, 3) (Y up, metres) or 263-d features (T, 263), or a ``.bvh``
(read with the motion package's importer). Features' root form: ``--root auto`` takes ``abs`` for
a file that a ``samples.json`` beside it lists as a ``generate`` sample's features (they are
global-root), else ``rel`` (the HumanML3D ``new_joint_vecs`` form).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from sceneadapt.errors import InputError
from sceneadapt.export.motion_input import output_errors
from sceneadapt.io import load_npy, save_npy
from sceneadapt.scene.files import read_scene_file

FORMATS = ("bvh", "glb", "mp4", "gif", "npy")


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", type=Path, help="joints (T, 22, 3) or features (T, 263) .npy, or a .bvh")
    p.add_argument("--to", required=True, help=f"output format: {' | '.join(FORMATS)}")
    p.add_argument("-o", "--out", type=Path, default=None,
                   help="output file (default: beside INPUT, named after it without _joints/_features)")
    p.add_argument("--scene", type=Path, default=None,
                   help="scene mesh (.obj/.ply/.glb/.gltf/.off) or TRUMANS occupancy grid (.npy): "
                        "the glb includes it, videos draw its footprint and colliding joints in red")
    p.add_argument("--z-up", action="store_true", help="the scene mesh is Z-up")
    p.add_argument("--fps", type=float, default=20.0, help="frame rate of the motion (HumanML3D: 20)")
    p.add_argument("--root", choices=("auto", "abs", "rel"), default="auto", help="root form of features input")
    p.add_argument("--offsets", choices=("fit", "target"), default="fit",
                   help="bvh/glb rest skeleton: bone lengths fitted to the clip, or the T2M target skeleton")
    p.add_argument("--translations", choices=("auto", "root", "all"), default="auto",
                   help="bvh/glb position channels: root only, every joint, or every joint only when "
                        "the rotations alone miss the joints by more than 1 mm (non-rigid generated motion)")
    p.add_argument("--title", default=None, help="video caption (default: the sample's text, if known)")


def _samples_row(path: Path) -> dict | None:
    """The row of ``samples.json`` beside ``path`` that names it (joints or features), if any."""
    index = path.parent / "samples.json"
    if not index.is_file():
        return None
    try:
        rows = json.loads(index.read_text()).get("samples", [])
    except (OSError, ValueError, AttributeError):
        return None
    for row in rows if isinstance(rows, list) else []:
        if isinstance(row, dict) and any(Path(str(row.get(k, ""))).name == path.name for k in ("joints", "features")):
            return row
    return None


def _load_motion(path: Path, root: str, fps: float) -> tuple[np.ndarray, bool, str]:
    """-> (joints or features array, abs_root, one-word description)."""
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        from sceneadapt.motion import bvh_to_t2m

        return bvh_to_t2m(path, fps=fps), False, "BVH joints"
    if suffix != ".npy":
        raise InputError(path, f"unsupported input type {suffix or '(none)'!r} "
                               "(use a .npy of joints/features or a .bvh)")
    arr = load_npy(path, dtype_kind="fiu")
    if arr.ndim == 2 and arr.shape[1] == 263:
        row = _samples_row(path)
        listed = row is not None and Path(str(row.get("features", ""))).name == path.name
        abs_root = root == "abs" or (root == "auto" and listed)
        return arr, abs_root, f"features ({'abs' if abs_root else 'rel'} root)"
    if arr.ndim == 3 and arr.shape[1:] == (22, 3):
        return arr, False, "joints"
    raise InputError(path, f"expected joints (T, 22, 3) or features (T, 263), got shape {tuple(arr.shape)}")


def _default_out(inp: Path, fmt: str) -> Path:
    stem = inp.stem
    for tail in ("_joints", "_features"):
        if stem.endswith(tail) and len(stem) > len(tail):
            stem = stem[: -len(tail)]
    out = inp.with_name(f"{stem}_joints.npy" if fmt == "npy" else f"{stem}.{fmt}")
    return out


def main(args: argparse.Namespace) -> int:
    from sceneadapt.export import as_joints, to_bvh, to_glb, to_video
    from sceneadapt.export.scene_geometry import colliding_joints

    fmt = str(args.to).lower().lstrip(".")
    if fmt not in FORMATS:
        raise InputError("--to", f"unknown format {args.to!r} (choose one of {', '.join(FORMATS)})")
    inp = Path(args.input)
    if not inp.is_file():
        raise InputError(inp, "file not found")
    out = Path(args.out) if args.out is not None else _default_out(inp, fmt)
    if out.suffix.lower() != f".{fmt}":
        raise InputError(out, f"output file must end in .{fmt} for --to {fmt}")
    if out.exists() and out.resolve() == inp.resolve():
        raise InputError(out, "output would overwrite the input (pass -o)")
    motion, abs_root, what = _load_motion(inp, args.root, args.fps)
    joints = as_joints(motion, abs_root=abs_root, where=inp)
    scene = read_scene_file(args.scene, args.z_up) if args.scene is not None else None
    detail = ""
    if fmt in ("bvh", "glb"):
        from sceneadapt.export.rig import joint_translations, solve_rig

        rig = solve_rig(joints, offsets=args.offsets, where=inp)
        how = "per-joint positions" if joint_translations(rig, args.translations) else "rotations only"
        detail = f", {how} (rotations alone are within {rig.rigid_error * 1000:.2f} mm)"
    if fmt == "bvh":
        to_bvh(joints, out, fps=args.fps, offsets=args.offsets, translations=args.translations)
    elif fmt == "glb":
        to_glb(joints, out, scene=scene, fps=args.fps, offsets=args.offsets, translations=args.translations)
    elif fmt in ("mp4", "gif"):
        colliding = colliding_joints(joints, scene) if scene is not None else None
        if colliding is not None:
            detail = f", {int(colliding.any(1).sum())} colliding frames in red"
        title = args.title if args.title is not None else (_samples_row(inp) or {}).get("text")
        to_video(joints, out, scene=scene, fps=args.fps, colliding=colliding,
                 title=str(title)[:40] if title else None)
    else:
        with output_errors(out):
            save_npy(out, joints.astype(np.float32))
    print(f"{inp}: {what}, {len(joints)} frames at {args.fps:g} fps -> {out}{detail}")
    return 0
