"""The evaluation-set builder (Supplementary §6): clearance filter, sitting frames, terrain exclusion,
pairing, reproducibility, and the ``sceneadapt evalset`` CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from fixtures_trumans import shared_trumans_fixture

from sceneadapt.commands import main
from sceneadapt.datamodules.trumans_release import TrumansRelease
from sceneadapt.errors import InputError
from sceneadapt.eval.evalset import build_evalset, load_evalset, needs_terrain, standing_frames, start_pool

# Supplementary §6's examples of excluded descriptions
PAPER_EXCLUDED = [
    "a person starts at the top of stairs and at a regular pace walks down stairs.",
    "a person walks down some stairs.",
    "a person stomps up some stairs.",
    "a person walks up a staircase, then stops.",
    "the person turns to their left and begins walking up what seem to be 3 stair steps.",
    "a person slowly walks forward and then up a flight of stairs.",
    "a person quickly climbs a flight of stairs.",
]
KEPT = [
    "a person walks forward.",
    "a man takes two steps forward and then turns around.",
    "someone steps to the left and waves.",
    "a person runs in a circle.",
    "a person jumps up and down.",
    "the person steps back, then steps forward again.",
]
MORE_EXCLUDED = ["a person climbing a ladder.", "a man walks up a ramp.", "someone steps up onto a box.",
                 "a person walks uphill slowly.", "a person goes upstairs"]


def write_hml_captions(root: Path, captions: dict[str, list[str]], split: str = "test") -> Path:
    (root / "texts").mkdir(parents=True, exist_ok=True)
    (root / f"{split}.txt").write_text("\n".join(captions) + "\n")
    for text_id, lines in captions.items():
        (root / "texts" / f"{text_id}.txt").write_text(
            "".join(f"{c}#{' '.join(w + '/OTHER' for w in c.split())}#0.0#0.0\n" for c in lines))
    return root


CAPTIONS = {
    "000001": [KEPT[0], PAPER_EXCLUDED[1], KEPT[1]],
    "000002": [PAPER_EXCLUDED[6], PAPER_EXCLUDED[0]],  # nothing left for this id
    "000003": [KEPT[2], KEPT[3], KEPT[4]],
    "M000004": [KEPT[5], MORE_EXCLUDED[2]],
}


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("world")
    (root / "trumans").symlink_to(shared_trumans_fixture(tmp_path_factory).root, target_is_directory=True)
    write_hml_captions(root / "humanml3d", CAPTIONS)
    return root


@pytest.fixture(scope="module")
def release(world) -> TrumansRelease:
    return TrumansRelease.open(world / "trumans")


@pytest.mark.parametrize("caption", PAPER_EXCLUDED + MORE_EXCLUDED)
def test_terrain_captions_are_excluded(caption):
    assert needs_terrain(caption)


@pytest.mark.parametrize("caption", KEPT)
def test_ordinary_captions_are_kept(caption):
    assert not needs_terrain(caption)


def test_sitting_frames_dropped(release):
    idx = standing_frames(release, min_root_height=0.65)
    seated = np.flatnonzero(release.seg_name == "seq_sit_b1")
    assert np.intersect1d(idx, seated).size == 0
    assert not release.bad[idx].any()
    walking = np.flatnonzero((release.seg_name != "seq_sit_b1") & ~release.bad)
    assert np.array_equal(idx, walking)  # every walking frame stands (pelvis ~0.8 m)


def test_clearance_filter_keeps_the_top_fraction(release):
    pool, summary = start_pool(release, top_fraction=0.1)
    idx = standing_frames(release)
    # independent clearance of every standing frame
    clear = np.empty(idx.size)
    for s in np.unique(release.scene_flag[idx]):
        sel = release.scene_flag[idx] == s
        clear[sel] = release.sdf(release.scene_list[s]).query(torch.from_numpy(release.joints[idx[sel], 0]).double()).numpy()
    k = int(np.ceil(0.1 * idx.size))
    assert summary["kept_frames"] == k == len(pool.frame)
    assert pool.clearance.min() >= np.sort(clear)[::-1][k - 1] - 1e-5
    assert np.isin(pool.frame, idx).all()
    np.testing.assert_allclose(pool.clearance, clear[np.searchsorted(idx, pool.frame)], atol=1e-4)
    # the filter matters: the kept frames are clearly more open than the median standing frame
    assert pool.clearance.min() > np.median(clear) + 0.05


def test_pairs_captions_with_start_poses(world, release):
    es = build_evalset(world / "humanml3d", world / "trumans", seed=3)
    entries = es["entries"]
    assert len(entries) == 6 and es["summary"]["excluded_terrain_captions"] == 4
    assert not any(needs_terrain(e["caption"]) for e in entries)
    pool, _ = start_pool(release)
    for e in entries:
        f = np.flatnonzero((release.seg_name == e["source_seg"]) & (release.frame_id == e["source_frame"]))
        assert f.size == 1 and f[0] in pool.frame
        assert e["scene"] == release.scene_list[release.scene_flag[f[0]]]
        assert (e["x"], e["z"]) == pytest.approx(tuple(release.joints[f[0], 0, [0, 2]]), abs=1e-5)
        assert e["clearance"] >= pool.clearance.min() - 1e-6
    # distinct text ids come first: 3 ids have eligible captions
    small = build_evalset(world / "humanml3d", world / "trumans", seed=3, num=3)["entries"]
    assert sorted(e["text_id"] for e in small) == ["000001", "000003", "M000004"]


def test_cli_is_reproducible(world, tmp_path, capsys):
    a, b, c = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "c.json"
    base = ["evalset", "--world", str(world), "--num", "5"]
    assert main(base + ["--out", str(a), "--seed", "1"]) == 0
    assert main(base + ["--out", str(b), "--seed", "1"]) == 0
    assert main(base + ["--out", str(c), "--seed", "2"]) == 0
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()
    entries = load_evalset(a)
    assert len(entries) == 5 and all(isinstance(e.heading, float) for e in entries)
    assert json.loads(a.read_text())["config"]["seed"] == 1
    assert "wrote 5 entries" in capsys.readouterr().out


@pytest.mark.parametrize(
    "edit, fault",
    [
        (lambda w: np.save(w / "trumans" / "scene_flag.npy", np.full(2220, 9)), "scene_flag.npy: frame 0 has scene index 9"),
        (lambda w: (w / "humanml3d" / "test.txt").unlink(), "test.txt: split file not found"),
        (lambda w: (w / "humanml3d" / "texts" / "000003.txt").write_text("no hashes here\n"), "000003.txt:1: expected"),
    ],
)
def test_cli_bad_input_one_line_no_output(world, tmp_path, capsys, edit, fault):
    import os
    import shutil

    bad = tmp_path / "w"
    # hard links for the big files (scenes, SDF cache: never edited), real copies of the rest
    shutil.copytree(world, bad, copy_function=os.link)
    for f in list((bad / "trumans").glob("*.npy")) + list((bad / "humanml3d").rglob("*.txt")):
        data = f.read_bytes()
        f.unlink()
        f.write_bytes(data)
    edit(bad)
    out = tmp_path / "out.json"
    assert main(["evalset", "--world", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert fault in err and "\n" not in err
    assert not out.exists() and not list(tmp_path.glob(".out.json*"))


def test_load_evalset_rejects_other_files(tmp_path):
    p = tmp_path / "x.json"
    p.write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(InputError, match="not a sceneadapt-evalset file"):
        load_evalset(p)
