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
from sceneadapt.io import atomic_write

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


