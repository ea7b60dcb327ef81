"""``sceneadapt view OUT_DIR [OUT_DIR ...]``: one self-contained HTML page that plays samples in their
scene — play/pause, a time slider, colliding joints in red per frame, several samples side by side:
one ``generate`` folder per scene guidance w_s, or an ``evaluate`` folder (its Table 1 methods — real
motion, MDM, SceneAdapt at each w_s — side by side for the same evaluation-set entries; needs the
recipe's ``save_joints: true``).

The page inlines everything: three.js (vendored, pinned: :data:`THREE_VERSION` from the npm
package ``three``, ``build/three.module.min.js``, MIT, its licence beside it in ``assets/``), the
joints (float32, base64), per-frame collision flags and the scene footprint (one box per 10 cm
cell, as tall as the obstacle). Nothing is fetched at run time: it works from ``file://``.
``#frame=N`` in the URL pauses on frame N (for links and the headless-browser test); ``#play`` plays.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import html
import json
import re
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from os import PathLike
from pathlib import Path
from typing import Sequence

import numpy as np

from sceneadapt.errors import InputError
from sceneadapt.export.motion_input import as_joints, check_fps, output_errors
from sceneadapt.export.rig import PARENTS
from sceneadapt.export.scene_geometry import Footprint, colliding_joints, footprint
from sceneadapt.export.video import CHAIN_RGB, CHAINS
from sceneadapt.io import atomic_write, inside_root, load_npy

THREE_VERSION = "0.170.0"
THREE_SHA256 = "08fd7545d13d2c7fb65ab691530a802dafefd638596501854f267d0fb13c39e7"
_ASSETS = resources.files("sceneadapt.export") / "assets"


@dataclass
class ViewerSample:
    """One panel: ``joints`` (T, 22, 3) world frame (Y up, metres) or features (T, 263);
    ``scene`` an OccupancyGrid / mesh-like / :class:`Footprint` or None; ``colliding`` (T, 22) bool
    (computed from ``scene`` when None and a non-footprint scene is given)."""

    label: str
    joints: np.ndarray
    scene: object = None
    colliding: np.ndarray | None = None


@lru_cache(maxsize=1)
def three_classic_script() -> str:
    """The vendored ES module as a classic script defining ``window.THREE``.

    A classic script runs while the page parses, so the first picture exists before the load
    event (a screenshot sees it); an inline module would need a blob URL and run later. The
    module's single trailing ``export{a as B, ...}`` becomes ``window.THREE = {B: a, ...}``.
    """
    source = (_ASSETS / "three.module.min.js").read_bytes()
    if hashlib.sha256(source).hexdigest() != THREE_SHA256:
        raise RuntimeError(f"assets/three.module.min.js is not the pinned three.js {THREE_VERSION} build")
    text = source.decode("utf-8")
    match = re.search(r"export\{([^}]*)\};?\s*$", text)
    if match is None or text.count("export{") != 1 or re.search(r"^import |[;}]import[ {]", text):
        raise RuntimeError("assets/three.module.min.js: expected one trailing export list and no imports")
    pairs = []
    for item in match.group(1).split(","):
        local, _, exported = item.strip().partition(" as ")
        pairs.append(f"{exported or local}:{local}")
    body = text[: match.start()] + "window.THREE={" + ",".join(pairs) + "};"
    # inside <script>: "</script" would end it early (the pinned build has none; escape anyway)
    return "(function(){" + re.sub(r"</(script)", r"<\\/\1", body, flags=re.I) + "\n})();"


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def viewer_html(samples: Sequence[ViewerSample], title: str = "sceneadapt samples", fps: float = 20.0,
                columns: int | None = None) -> str:
    """The page for ``samples`` (module docstring); ``columns`` panels per row (default: a square-ish grid)."""
    if not samples:
        raise InputError(None, "no samples to view")
    fps = check_fps(fps)
    scenes: list[dict] = []
    scene_index: dict[int, int | None] = {}  # id(scene) -> its footprint's index (None: no obstacle)
    rows = []
    for s in samples:
        joints = as_joints(s.joints, where=s.label)
        colliding = s.colliding
        key = None
        if s.scene is not None:
            if id(s.scene) not in scene_index:
                fp = s.scene if isinstance(s.scene, Footprint) else footprint(s.scene)
                scene_index[id(s.scene)] = None if fp is None else len(scenes)
                if fp is not None:
                    scenes.append({"cell": fp.cell, "x0": _b64(fp.x0.astype(np.float32)),
                                   "z0": _b64(fp.z0.astype(np.float32)), "height": _b64(fp.height.astype(np.float32))})
            key = scene_index[id(s.scene)]
            if colliding is None and not isinstance(s.scene, Footprint):
                colliding = colliding_joints(joints, s.scene)
        if colliding is not None:
            colliding = np.asarray(colliding, dtype=bool)
            if colliding.shape != joints.shape[:2]:
                raise InputError(s.label, f"colliding mask must be {joints.shape[:2]}, got {colliding.shape}")
        rows.append({"label": str(s.label), "frames": int(len(joints)), "joints": _b64(joints.astype(np.float32)),
                     "colliding": None if colliding is None else _b64(colliding.astype(np.uint8)), "scene": key})
    chain_of = [0] * len(PARENTS)
    for k, chain in enumerate(CHAINS):
        for j in chain[1:]:
            chain_of[j] = k
    data = {"fps": fps, "columns": int(columns or np.ceil(np.sqrt(len(rows)))), "parents": PARENTS.tolist(), "chain_of": chain_of, "chain_rgb": [list(c) for c in CHAIN_RGB],
            "samples": rows, "scenes": scenes}
    payload = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    fields = {"__TITLE__": html.escape(title), "__THREE_VERSION__": THREE_VERSION, "__DATA__": payload,
              "__THREE_JS__": three_classic_script()}
    template = (_ASSETS / "viewer.html").read_text(encoding="utf-8")
    # one pass, so text inside a replacement (a label, the library) is never substituted again
    return re.sub("|".join(map(re.escape, fields)), lambda m: fields[m.group(0)], template)


def write_viewer(path: str | PathLike, samples: Sequence[ViewerSample], title: str = "sceneadapt samples",
                 fps: float = 20.0, columns: int | None = None) -> Path:
    """Write the viewer page to ``path`` (atomic). Returns ``path``."""
    path = Path(path)
    if path.suffix.lower() not in (".html", ".htm"):
        raise InputError(path, f"the viewer is an .html file, got {path.suffix or '(none)'!r}")
    page = viewer_html(samples, title=title, fps=fps, columns=columns)
    with output_errors(path), atomic_write(path, "w") as f:
        f.write(page)
    return path


# ---------------------------------------------------------------------------------------------
# CLI


def view_arguments(p: argparse.ArgumentParser) -> None:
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
    from sceneadapt.export.cli import load_scene_arg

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
            cache[key] = footprint_and_grid(load_scene_arg(scene_path, key[1]))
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


def view_main(args: argparse.Namespace) -> int:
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
