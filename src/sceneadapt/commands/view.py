"""``sceneadapt view FOLDER... -o page.html``: a self-contained HTML viewer of saved samples, or of an
evaluation's samples (:mod:`sceneadapt.export.viewer`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from sceneadapt.errors import InputError
from sceneadapt.export.scene_geometry import Footprint, colliding_joints, footprint
from sceneadapt.export.viewer import ViewerSample, write_viewer
from sceneadapt.io import inside_root, load_npy


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out_dirs", nargs="+", type=Path,
                   help="generate output folders (samples.json + <stem>_joints.npy), folders of *_joints.npy, or an "
                        "evaluate output folder (results.json; methods side by side); several are shown side by side")
    p.add_argument("-o", "--out", type=Path, default=None, help="page to write (default: FIRST_DIR/viewer.html)")
    p.add_argument("--scene", type=Path, default=None,
                   help="scene for every sample (default: each folder's generate --scene, if any)")
    p.add_argument("--z-up", action="store_true", help="--scene mesh is Z-up")
    p.add_argument("--title", default=None, help="page title")
    p.add_argument("--entries", type=int, default=2,
                   help="evaluate output folder: evaluation-set entries to show (one row of methods each)")


def _folder_samples(folder: Path, scene_override: Path | None, z_up: bool, cache: dict) -> list[ViewerSample]:
    from sceneadapt.scene.files import read_scene_file

    if not folder.is_dir():
        raise InputError(folder, "not a folder")
    index = folder / "samples.json"
    args: dict = {}
    if index.is_file():
        try:
            doc = json.loads(index.read_text())
            rows, args = doc["samples"], doc.get("args") or {}
            paths = [(folder / Path(str(r["joints"])).name, r) for r in rows]
        except (ValueError, KeyError, TypeError) as e:
            raise InputError(index, f"not a generate samples.json ({type(e).__name__}: {e})") from None
    else:
        paths = [(p, {}) for p in sorted(folder.glob("*_joints.npy"))]
    if not paths:
        raise InputError(folder, "no samples (neither samples.json nor *_joints.npy)")
    scene_path = scene_override if scene_override is not None else (Path(args["scene"]) if args.get("scene") else None)
    scene = None
    if scene_path is not None:
        key = (str(scene_path), bool(z_up if scene_override is not None else args.get("z_up", False)))
        if key not in cache:
            cache[key] = footprint_and_grid(read_scene_file(scene_path, key[1]))
        scene = cache[key]
    # the guidance weights label the panel (w_s only means something with a scene)
    weights = [k for k in ("wt", "ws") if isinstance(args.get(k), (int, float)) and (k != "ws" or scene)]
    tag = ", ".join(f"{k} {args[k]:g}" for k in weights)
    out = []
    for p, row in paths:
        joints = load_npy(p, shape=(None, 22, 3), finite=True, dtype_kind="f")
        name = folder.name + "/" + p.name.removesuffix("_joints.npy")
        label = " · ".join(x for x in (name, tag, str(row.get("text", ""))[:60]) if x)
        colliding = None if scene is None else colliding_joints(joints, scene[1])
        out.append(ViewerSample(label, joints, None if scene is None else scene[0], colliding))
    return out


def _evaluate_samples(folder: Path, entries: int) -> tuple[list[ViewerSample], int]:
    """An ``evaluate`` output folder (results.json + samples/*.npz saved with ``save_joints: true``):
    the first ``entries`` evaluation-set entries, each a row of panels, one per Table 1 method
    (real motion, MDM, SceneAdapt at each w_s), in the entry's TRUMANS scene. -> (samples, columns)."""
    index = folder / "results.json"
    try:
        doc = json.loads(index.read_text())
        recipe = doc["recipe"]
        rows, trumans = doc["tables"]["scene_t2m"], (recipe["data"] if "data" in recipe else recipe)["trumans"]  # 0.1: flat
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(index, f"not an evaluate results.json ({type(e).__name__}: {e})") from None
    records = []
    for row in rows:
        for f in row.get("files") or []:
            path = inside_root(folder, f["record"])
            if path.is_file():
                with np.load(path, allow_pickle=False) as z:
                    if "world_joints" in z.files:
                        records.append((row["name"], {k: z[k] for k in ("entry", "lengths", "scene", "world_joints")}))
                break  # replication 0: every row saw the same entries
    if not records:
        raise InputError(index, "no per-sample joints saved (set `save_joints: true` in the evaluation recipe)")
    release = None
    if Path(trumans).is_dir():
        from sceneadapt.datamodules.trumans_release import TrumansRelease

        release = TrumansRelease.open(trumans)
    shown = [int(e) for e in records[0][1]["entry"][: max(1, entries)]]
    footprints: dict[str, object] = {}
    out = []
    for entry in shown:
        for name, rec in records:
            hit = np.flatnonzero(rec["entry"] == entry)
            if hit.size == 0:
                continue
            i = int(hit[0])
            joints = rec["world_joints"][i, : int(rec["lengths"][i])]
            scene_name = str(rec["scene"][i])
            fp = colliding = None
            if release is not None:
                if scene_name not in footprints:
                    footprints[scene_name] = footprint(release.occupancy(scene_name))
                fp = footprints[scene_name]
                colliding = colliding_joints(joints, release.sdf(scene_name))
            out.append(ViewerSample(f"{name} · entry {entry} ({scene_name})", joints, fp, colliding))
    return out, len(records)


def footprint_and_grid(scene: object) -> tuple[Footprint | None, object]:
    """(footprint for drawing, the scene as an SDF for collisions) from a loaded scene."""
    from sceneadapt.scene import OccupancyGrid, SDFGrid, as_parts, voxelize

    if isinstance(scene, OccupancyGrid):  # a TRUMANS Scene/ grid: solid beyond its x/z faces
        return footprint(scene), SDFGrid.from_occupancy(scene, "solid")
    grid = voxelize(as_parts(scene), voxel=0.02)
    return footprint(grid), SDFGrid.from_occupancy(grid)


def main(args: argparse.Namespace) -> int:
    cache: dict = {}
    samples: list[ViewerSample] = []
    columns = None
    for d in map(Path, args.out_dirs):
        if (d / "results.json").is_file():  # an evaluate report folder
            got, columns = _evaluate_samples(d, args.entries)
            samples += got
        else:
            samples += _folder_samples(d, args.scene, args.z_up, cache)
    out = args.out if args.out is not None else Path(args.out_dirs[0]) / "viewer.html"
    title = args.title or " | ".join(Path(d).name for d in args.out_dirs)
    write_viewer(out, samples, title=title, columns=columns if len(args.out_dirs) == 1 else None)
    print(f"{len(samples)} sample(s) from {len(args.out_dirs)} folder(s) -> {out} "
          "(open it in a browser; no network needed)")
    return 0
