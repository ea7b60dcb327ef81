"""The embedded world's rooms: varied shapes (off-centre, L), every requested furniture piece placed (or the
room drawn again, or an InputError naming the count), the layout sidecar written and read back, walks whose
straight line is blocked, and ``--rooms`` / ``--seqs-per-room`` validated before anything is written."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from sceneadapt.commands import main
from sceneadapt.datamodules.synthetic import rooms as R
from sceneadapt.datamodules.synthetic.layout import LAYOUT_FILE, line_blocked, load_room_layout, near_furniture, walk_segments, walls_only
from sceneadapt.datamodules.synthetic.paths import ClearanceMap
from sceneadapt.datamodules.synthetic.writer_trumans import write_trumans
from sceneadapt.errors import InputError


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("rooms") / "trumans"
    write_trumans(root, 3, 2, seed=1, progress=False)
    return root


def _inside(interior, x: float, z: float) -> bool:
    return any(r[0] < x < r[2] and r[1] < z < r[3] for r in interior)


def test_every_requested_piece_is_placed_and_shapes_vary():
    shapes = set()
    for r in range(24):
        rng = np.random.default_rng([0, 2, r])
        room = R.make_room(rng, f"room_{r:03d}", n_furniture=(3, 4))
        shapes.add(room.shape)
        assert 3 <= len(room.pieces) <= 4  # all of them, not what a placement loop happened to fit
        assert 2 * sum(f.free_standing for f in room.pieces) >= len(room.pieces)  # half stand free at least
        for f in room.pieces:  # inside the interior, clear of each other
            x0, z0, x1, z1 = f.box
            assert _inside(room.interior, (x0 + x1) / 2, (z0 + z1) / 2) and f.height > 0.3
        xs = [r_[0] for r_ in room.interior] + [r_[2] for r_ in room.interior]
        zs = [r_[1] for r_ in room.interior] + [r_[3] for r_ in room.interior]
        assert min(xs) >= -2.85 - 1e-9 and max(xs) <= 2.85 + 1e-9 and min(zs) >= -3.85 - 1e-9 and max(zs) <= 3.85 + 1e-9
        if room.shape == "L":
            assert len(room.interior) == 2
        if room.shape == "offset":
            (x0, z0, x1, z1), = room.interior
            assert abs(x0 + x1) > 0.05 or abs(z0 + z1) > 0.05
    assert shapes == {"rect", "offset", "L"}


def test_a_room_that_cannot_hold_its_furniture_is_an_input_error():
    with pytest.raises(InputError, match="furniture count"):
        R.make_room(np.random.default_rng(0), "room_000", n_furniture=(40, 40))


def test_layout_sidecar_written_and_loaded(scenes):
    from sceneadapt.scene import OccupancyGrid

    assert (scenes / LAYOUT_FILE).is_file()
    layout = load_room_layout(scenes)
    names = list(np.load(scenes / "scene_list.npy"))
    assert list(layout) == names
    room = layout[names[0]]
    assert room.furniture and all(len(f.box) == 4 and f.box[0] < f.box[2] for f in room.furniture)
    f = room.furniture[0]
    pts = np.array([[(f.box[0] + f.box[2]) / 2, f.height / 2, (f.box[1] + f.box[3]) / 2],
                    [(f.box[0] + f.box[2]) / 2, f.height + 0.5, (f.box[1] + f.box[3]) / 2]])
    assert near_furniture(room, pts).tolist() == [True, False]  # inside it; above it
    grid = OccupancyGrid.load(scenes / "Scene" / f"{names[0]}.npy")
    bare = walls_only(grid.occupancy, grid.origin, float(grid.spacing[0]), room)
    assert bare.sum() < grid.occupancy.sum() and (bare <= grid.occupancy).all()
    assert bare[[0, -1]].all() and bare[:, :, [0, -1]].all()  # the walls stay
    assert load_room_layout(scenes.parent) is None  # real TRUMANS: no sidecar


def test_most_walks_have_a_blocked_straight_line(scenes):
    from sceneadapt.scene import OccupancyGrid

    joints, seg = np.load(scenes / "human_joints.npy"), np.load(scenes / "seg_name.npy")
    flag, names = np.load(scenes / "scene_flag.npy"), np.load(scenes / "scene_list.npy")
    walks = blocked = 0
    for s, name in enumerate(names):
        g = OccupancyGrid.load(scenes / "Scene" / f"{name}.npy")
        cmap = ClearanceMap.from_occupancy(g.occupancy, (g.origin[0], g.origin[2]), float(g.spacing[0]))
        for q in np.unique(seg[flag == s]):
            root = joints[seg == q][:, 0, [0, 2]].astype(np.float64)
            assert float(cmap.at(joints[seg == q][..., [0, 2]]).min()) >= 0.04  # clear of the room: CFR 0
            for a, b in walk_segments(root):
                walks += 1
                blocked += line_blocked(cmap, root[a], root[b])
    assert walks >= 12 and blocked / walks > 0.6  # the generator aims at ~0.85 (DETOUR_PROB 0.7 plus chance)


def _hash_tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*"))
            if p.is_file()}


def test_rooms_option_same_bytes_for_the_same_seed(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        assert main(["synth", str(out), "--size", "tiny", "--rooms", "2", "--seqs-per-room", "1", "--seed", "5",
                     "--no-progress", "--workers", "1" if out == a else "2"]) == 0
    ha, hb = _hash_tree(a), _hash_tree(b)
    assert ha == hb and "trumans/room_layout.json" in ha and "trumans/Scene/room_001.npy" in ha


@pytest.mark.parametrize("argv, option", [
    (["--rooms", "0"], "--rooms"), (["--rooms", "x"], "--rooms"), (["--rooms", "1000"], "--rooms"),
    (["--seqs-per-room", "0"], "--seqs-per-room"), (["--seqs-per-room", "1.5"], "--seqs-per-room")])
def test_bad_room_options_exit_2_and_write_nothing(tmp_path, capsys, argv, option):
    out = tmp_path / "w"
    assert main(["synth", str(out), "--size", "tiny", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and option in err[0]
    assert not out.exists()


def test_unfurnishable_room_exits_2_and_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(R, "M2_PER_PIECE", (0.1, 0.1))  # far more pieces than any room holds
    monkeypatch.setattr(R, "ROOM_DRAWS", 2)
    out = tmp_path / "w"
    assert main(["synth", str(out), "--size", "tiny", "--no-progress", "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "furniture count" in err[0] and "room_000" in err[0]
    assert not out.exists()
