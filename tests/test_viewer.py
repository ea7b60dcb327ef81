"""The browser viewer: a self-contained page (pinned three.js inlined, nothing fetched), checked in
real headless Chromium (Debian ``chromium``): the skeleton is drawn, moving to another frame (the
URL's ``#frame=N`` drives the same code path as the slider) changes the picture, and colliding
joints turn red. Skips only when Chromium is not installed."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from sceneadapt.commands import main
from sceneadapt.errors import InputError
from sceneadapt.export.video import CHAIN_RGB, COLLISION_RGB
from sceneadapt.export.viewer import THREE_SHA256, THREE_VERSION, ViewerSample, viewer_html, write_viewer
from sceneadapt.scene import OccupancyGrid

ASSETS = Path(__file__).resolve().parents[1] / "src" / "sceneadapt" / "export" / "assets"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars"]
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (Debian: apt-get install -y chromium)")


@pytest.fixture(scope="module")
def clip(hml_sample) -> np.ndarray:
    return np.load(hml_sample / "new_joints" / "012314.npy")[:40]


@pytest.fixture(scope="module")
def room(clip) -> OccupancyGrid:
    """A 0.6 m box around the pelvis of frame 30 (not reached at frame 0)."""
    occ = np.zeros((80, 40, 80), dtype=bool)
    occ[34:46, 0:24, 34:46] = True
    return OccupancyGrid(occ, origin=[clip[30, 0, 0] - 2.0, 0.0, clip[30, 0, 2] - 2.0], spacing=[0.05] * 3)


def _chromium(tmp_path: Path, url: str, *args: str) -> subprocess.CompletedProcess:
    profile = tmp_path / f"profile{len(list(tmp_path.glob('profile*')))}"  # a fresh one per run
    return subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args, url],
                          capture_output=True, text=True, timeout=120)


def _screenshot(tmp_path: Path, page: Path, frame: int) -> np.ndarray:
    shot = tmp_path / f"frame{frame}.png"
    run = _chromium(tmp_path, f"{page.as_uri()}#frame={frame}", "--window-size=640,480", f"--screenshot={shot}")
    assert shot.is_file(), run.stderr[-2000:]
    return np.asarray(Image.open(shot).convert("RGB")).astype(int)


def _count(img: np.ndarray, rgb, tol: int = 12) -> int:
    return int((np.abs(img - np.array(rgb)).max(-1) <= tol).sum())


def test_vendored_three_is_pinned_and_licensed():
    source = (ASSETS / "three.module.min.js").read_bytes()
    assert hashlib.sha256(source).hexdigest() == THREE_SHA256
    assert f'const t="{THREE_VERSION.split(".")[1]}"' in source[:2000].decode()  # three's REVISION
    assert "MIT License" in (ASSETS / "LICENSE-three.txt").read_text()


def test_page_is_self_contained(clip):
    page = viewer_html([ViewerSample("a </script> label", clip)])
    assert not re.search(r"<script[^>]*\bsrc=|<link\b|<img\b|\bimport\s*\(", page)
    assert page.count("</script>") == 3  # data, three.js, the viewer: the label was escaped
    data = json.loads(re.search(r'id="motion-data">(.*?)</script>', page, re.S).group(1))
    assert data["samples"][0]["frames"] == len(clip) and data["samples"][0]["colliding"] is None


@needs_chromium
def test_headless_chromium_draws_and_moves(clip, room, tmp_path):
    page = write_viewer(tmp_path / "viewer.html", [ViewerSample("w_s 0.5", clip, room)])
    first, later = _screenshot(tmp_path, page, 0), _screenshot(tmp_path, page, 30)
    limbs = CHAIN_RGB[:2] + CHAIN_RGB[3:]  # the four coloured limb chains
    for rgb in limbs:
        assert _count(first, rgb) > 30, rgb
    # at frame 30 part of the body is inside the box (drawn there as a faint ghost only)
    assert sum(_count(later, rgb) > 30 for rgb in limbs) >= 2
    body = slice(60, None)  # below the control bar
    assert np.abs(first[body] - later[body]).mean() > 1.0  # another frame, another picture
    assert _count(first, COLLISION_RGB, 30) == 0
    assert _count(later, COLLISION_RGB, 30) > 10  # frame 30 is inside the box: red joints
    dom = _chromium(tmp_path, f"{page.as_uri()}#frame=30", "--dump-dom").stdout
    assert "webgl, 1 sample, frame 30 (paused)" in dom
    assert re.search(r'id="frame">31 / 40<', dom)
    assert re.search(r'class="hits">\d+ colliding joints?<', dom)


@needs_chromium
def test_side_by_side(clip, tmp_path):
    page = write_viewer(tmp_path / "v.html", [ViewerSample("w_s 0", clip), ViewerSample("w_s 2", clip[::-1].copy())])
    img = _screenshot(tmp_path, page, 5)
    left, right = img[60:, :320], img[60:, 320:]
    for half in (left, right):
        assert _count(half, CHAIN_RGB[1]) > 20  # each panel shows a skeleton
    assert np.abs(left[:, :318] - right[:, :318]).mean() > 1.0  # different samples


def _fake_generate_dir(tmp: Path, name: str, joints: np.ndarray, ws: float, scene: Path | None) -> Path:
    out = tmp / name
    out.mkdir()
    np.save(out / "sample00_joints.npy", joints.astype(np.float32))
    args = {"ws": ws, "wt": 2.5, "scene": None if scene is None else str(scene), "z_up": False}
    rows = [{"text": "a person walks", "joints": str(out / "sample00_joints.npy"), "features": str(out / "sample00_features.npy")}]
    (out / "samples.json").write_text(json.dumps({"args": args, "samples": rows}))
    return out


def test_view_cli_side_by_side(clip, tmp_path, capsys):
    box = trimesh.creation.box(extents=[0.6, 1.2, 0.6])
    box.apply_translation([clip[30, 0, 0], 0.6, clip[30, 0, 2]])
    scene = tmp_path / "room.ply"
    box.export(scene)
    a = _fake_generate_dir(tmp_path, "ws0", clip, 0.0, scene)
    b = _fake_generate_dir(tmp_path, "ws1", clip[::-1].copy(), 1.0, scene)
    assert main(["view", str(a), str(b), "-o", str(tmp_path / "cmp.html")]) == 0
    assert "2 sample(s) from 2 folder(s)" in capsys.readouterr().out
    page = (tmp_path / "cmp.html").read_text()
    data = json.loads(re.search(r'id="motion-data">(.*?)</script>', page, re.S).group(1))
    labels = [s["label"] for s in data["samples"]]
    assert "ws 0" in labels[0] and "ws 1" in labels[1] and "a person walks" in labels[0]
    assert len(data["scenes"]) == 1 and data["samples"][1]["scene"] == 0  # one scene, shared
    assert all(s["colliding"] is not None for s in data["samples"])


def test_view_cli_bad_input(tmp_path, capsys):
    assert main(["view", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing: not a folder" in err[0]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["view", str(empty)]) == 2
    assert "no samples" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    np.save(bad / "x_joints.npy", np.zeros((5, 21, 3), np.float32))
    assert main(["view", str(bad), "-o", str(tmp_path / "v.html")]) == 2
    assert "expected shape (N, 22, 3)" in capsys.readouterr().err
    assert not (tmp_path / "v.html").exists()
    with pytest.raises(InputError, match="an .html file"):
        write_viewer(tmp_path / "v.txt", [ViewerSample("a", np.zeros((2, 22, 3)))])


def _fake_evaluate_dir(tmp: Path, clip: np.ndarray, trumans: Path, save_joints: bool = True) -> Path:
    """An evaluate output folder: results.json + samples/<row>_rep0.npz (entries in length order)."""
    out = tmp / "eval"
    (out / "samples").mkdir(parents=True)
    into_box = clip - clip[:1, :1] * np.array([1, 0, 1]) + np.array([1.0, 0.0, 1.5])  # walks into room_a's box
    rows = []
    for k, (name, joints) in enumerate([("Real motion (test vs train)", clip), ("MDM (Stage 0)", clip[::-1]),
                                        ("SceneAdapt (w_s = 1)", into_box)]):
        rec = {"entry": np.array([7, 3]), "lengths": np.array([len(clip), 20]), "scene": np.array(["room_a", "room_a"]),
               "motion_emb": np.zeros((2, 4), np.float32)}
        if save_joints:
            rec["world_joints"] = np.stack([joints, joints]).astype(np.float32)
        np.savez(out / "samples" / f"row{k}_rep0.npz", **rec)
        rows.append({"name": name, "files": [{"record": f"samples/row{k}_rep0.npz"}]})
    (out / "results.json").write_text(json.dumps({"tables": {"scene_t2m": rows}, "recipe": {"trumans": str(trumans)}}))
    return out


def test_view_evaluate_folder(clip, tmp_path, tmp_path_factory, capsys):
    from fixtures_trumans import shared_trumans_fixture

    trumans = shared_trumans_fixture(tmp_path_factory).root  # its SDFs are cached for the test run
    out = _fake_evaluate_dir(tmp_path, clip, trumans)
    assert main(["view", str(out), "--entries", "2"]) == 0
    assert "6 sample(s) from 1 folder(s)" in capsys.readouterr().out
    page = (out / "viewer.html").read_text()
    data = json.loads(re.search(r'id="motion-data">(.*?)</script>', page, re.S).group(1))
    assert data["columns"] == 3  # one column per method, one row per entry
    labels = [s["label"] for s in data["samples"]]
    assert labels[0].startswith("Real motion") and "entry 7 (room_a)" in labels[0]
    assert labels[2].startswith("SceneAdapt (w_s = 1)") and "entry 3" in labels[3]
    assert [s["frames"] for s in data["samples"]] == [len(clip)] * 3 + [20] * 3  # padding cut at each length
    assert len(data["scenes"]) == 1 and all(s["scene"] == 0 for s in data["samples"])
    import base64

    hits = [np.frombuffer(base64.b64decode(s["colliding"]), np.uint8).sum() for s in data["samples"]]
    assert hits[2] > 0 and hits[0] == 0  # the clip walked into the box collides, the real one does not


def test_view_evaluate_folder_without_joints(clip, tmp_path, capsys):
    out = _fake_evaluate_dir(tmp_path, clip, tmp_path / "no_trumans", save_joints=False)
    assert main(["view", str(out)]) == 2
    assert "set `save_joints: true`" in capsys.readouterr().err
