"""The TRUMANS split rule (datamodules/trumans_split.py): by room or by sequence, ``auto``, room list files,
and the evaluation set and DataModule sharing it, on a release with many rooms."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from fixtures_trumans import DEFAULT_SEQUENCES, shared_trumans_fixture, write_trumans_fixture
from test_evalset import CAPTIONS, write_hml_captions

from sceneadapt.commands import main
from sceneadapt.datamodules.trumans import TrumansDataModule
from sceneadapt.datamodules.trumans_split import AUTO_MIN_ROOMS, SPLITS, room_hash_split, split_rule
from sceneadapt.errors import InputError
from sceneadapt.eval.evalset import build_evalset, evalset_split, load_evalset
from sceneadapt.eval.scenes import other_room_partners
from sceneadapt.io import cache_dir_for

FILLERS = [f"room_{i}" for i in range(10)]


def held_out_room() -> str:
    """A name the room hash puts in test next to room_a (train) and the fillers (searched deterministically,
    so the many-room fixture is the same on every run)."""
    for k in range(10_000):
        split = room_hash_split(["room_a", f"room_t{k}", *FILLERS], 0.05, 0.05)
        if split["room_a"] == "train" and split[f"room_t{k}"] == "test":
            return f"room_t{k}"
    raise AssertionError("no name found")


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    return shared_trumans_fixture(tmp_path_factory)


@pytest.fixture(scope="module")
def many_rooms(tmp_path_factory, shared) -> Path:
    """A world whose TRUMANS release lists 12 rooms: the fixture's sequences in room_a (a train room) and
    room_b renamed to :func:`held_out_room` (a test room), ten more rooms without sequences. Scenes and SDF
    cache files are hard links of the shared fixture's (same sizes and mtimes, hence the same cache keys)."""
    world = tmp_path_factory.mktemp("many_rooms")
    root, test_room = world / "trumans", held_out_room()
    write_trumans_fixture(root, sequences=DEFAULT_SEQUENCES, bad_frames=None, scenes=False)
    np.save(root / "scene_list.npy", np.array(["room_a", test_room, *FILLERS]))  # scene_flag 0, 1 keep their rooms
    sdf_dir = cache_dir_for("trumans", root) / "sdf"
    sdf_dir.mkdir(parents=True, exist_ok=True)
    rename = {"room_a": "room_a", "room_b": test_room}
    for f in (shared.root / "Scene").glob("*.npy"):
        os.link(f, root / "Scene" / f"{rename[f.stem]}.npy")
    for f in (cache_dir_for("trumans", shared.root) / "sdf").glob("*.npy"):
        name, key = f.stem.rsplit("-", 1)
        os.link(f, sdf_dir / f"{rename[name]}-{key}.npy")
    write_hml_captions(world / "humanml3d", CAPTIONS)
    return world


def test_room_hash_split_gives_val_and_test_rooms_and_is_stable():
    for n in range(3, 30):
        rooms = [f"scene_{n}_{i:03d}" for i in range(n)]
        split = room_hash_split(rooms, 0.05, 0.05)
        assert set(split) == set(rooms)  # every room in exactly one split
        counts = {s: sum(v == s for v in split.values()) for s in SPLITS}
        assert counts["val"] >= 1 and counts["test"] >= (2 if n >= AUTO_MIN_ROOMS else 1) and counts["train"] >= 1
        assert room_hash_split(list(reversed(rooms)), 0.05, 0.05) == split
    assert set(room_hash_split(["a", "b"], 0.05, 0.05).values()) <= set(SPLITS)  # 2 rooms: no guarantee
    big = room_hash_split([f"r{i}" for i in range(2000)], 0.1, 0.2)  # the fractions hold on many rooms
    assert 0.07 < sum(v == "val" for v in big.values()) / 2000 < 0.13
    assert 0.17 < sum(v == "test" for v in big.values()) / 2000 < 0.23


def test_auto_picks_sequence_below_ten_rooms_and_room_from_ten(tmp_path):
    assert split_rule(tmp_path, ["room_a"]).by == "sequence"
    assert split_rule(tmp_path, ["room_a", "room_b"]).by == "sequence"
    assert split_rule(tmp_path, [f"r{i}" for i in range(AUTO_MIN_ROOMS)]).by == "room"
    assert split_rule(tmp_path, ["room_a"], "room").by == "room"
    (tmp_path / "train.txt").write_text("seq\n")  # sequence split files keep deciding under auto
    assert split_rule(tmp_path, [f"r{i}" for i in range(20)]).source == "files"
    assert split_rule(tmp_path, [f"r{i}" for i in range(20)]).by == "sequence"
    with pytest.raises(InputError, match="split_by: must be one of auto | sequence | room"):
        split_rule(tmp_path, ["r"], "rooms")


def test_room_files_decide_and_refuse_a_room_in_none_or_two(tmp_path):
    rooms = ["a", "b", "c", "d"]
    (tmp_path / "train_rooms.txt").write_text("a\nb\n")
    (tmp_path / "val_rooms.txt").write_text("c\n")
    (tmp_path / "test_rooms.txt").write_text("d\n")
    rule = split_rule(tmp_path, rooms)
    assert (rule.by, rule.source) == ("room", "files")
    assert [rule.rooms_of(s) for s in SPLITS] == [["a", "b"], ["c"], ["d"]]
    assert rule.in_split("any_seq", "d", "test") and not rule.in_split("any_seq", "d", "train")
    assert split_rule(tmp_path, rooms, "sequence").by == "sequence"  # an explicit sequence split ignores them
    (tmp_path / "test_rooms.txt").write_text("\n")
    with pytest.raises(InputError) as e:
        split_rule(tmp_path, rooms)
    assert str(e.value) == (f"{tmp_path / 'train_rooms.txt'}: room 'd' of scene_list.npy is listed in none of "
                            "train_rooms.txt, val_rooms.txt, test_rooms.txt")
    (tmp_path / "test_rooms.txt").write_text("d\nb\n")
    with pytest.raises(InputError, match=r"test_rooms.txt: room 'b' is also listed in train_rooms.txt"):
        split_rule(tmp_path, rooms)


def test_datamodule_room_split_keeps_rooms_apart(many_rooms):
    root, test_room = many_rooms / "trumans", held_out_room()
    dm = TrumansDataModule(str(root))
    dm.setup()
    assert dm.split_rule().by == "room" and dm.hparams.split_by == "auto"
    rooms = {s: {dm.release.scene_list[int(i)] for i in dm.arrays["scene_index"][dm.splits[s]]} for s in SPLITS}
    assert rooms["train"] == {"room_a"} and rooms["test"] == {test_room} and not rooms["val"]
    assert all(not (rooms[a] & rooms[b]) for a in SPLITS for b in SPLITS if a < b)
    assert sum(len(v) for v in dm.splits.values()) == len(dm.arrays["seg_name"])  # every clip in one split
    # the same cache, split by sequence instead
    seq = TrumansDataModule(str(root), split_by="sequence",
                            normalizer=dm.normalizer.to_dict(), val_fraction=0.3, test_fraction=0.3)
    seq.setup()
    assert seq.loaded_from_cache and seq.split_rule().by == "sequence"
    # one split's preprocessing is keyed by the rule and holds that split's rooms only
    only = TrumansDataModule(str(root), preprocess_split="test",
                             normalizer=dm.normalizer.to_dict())
    only.setup()
    assert set(only.arrays["seg_name"]) == {"seq_walk_b0"}  # the test room's walk (its seated sequence is short)
    np.testing.assert_array_equal(only.arrays["features"], dm.arrays["features"][dm.splits["test"]])


def test_evalset_draws_start_poses_in_test_rooms_only(many_rooms):
    test_room = held_out_room()
    es = build_evalset(many_rooms / "humanml3d", many_rooms / "trumans", seed=1)
    split = es["summary"]["split"]
    assert es["config"]["split_by"] == "auto" and (split["by"], split["source"]) == ("room", "hash")
    assert test_room in split["rooms"] and "room_a" not in split["rooms"] and len(split["rooms"]) >= 2
    assert es["entries"] and {e["scene"] for e in es["entries"]} == {test_room}
    assert (other_room_partners(load_evalset_entries(es)) == -1).all()  # one test room: no other-room partner
    # a val set's start poses come from the val rooms (here one filler room with no sequence: refused), never
    # from the test rooms
    val_rooms = split_rule(many_rooms / "trumans", [*FILLERS, "room_a", test_room]).rooms_of("val")
    with pytest.raises(InputError, match=f"in the rooms {', '.join(val_rooms)} to take start poses from"):
        build_evalset(many_rooms / "humanml3d", many_rooms / "trumans", seed=1, split="val")
    # by sequence, as before: start poses from every room (the 2-room fixture gives both)
    old = build_evalset(many_rooms / "humanml3d", many_rooms / "trumans", seed=1, split_by="sequence")
    assert {e["scene"] for e in old["entries"]} == {"room_a", test_room}


def load_evalset_entries(es: dict) -> list:
    from sceneadapt.eval.evalset import EvalEntry

    return [EvalEntry(**e) for e in es["entries"]]


def test_evalset_cli_split_by_and_room_file_errors(many_rooms, tmp_path, capsys):
    import shutil

    out = tmp_path / "es.json"
    assert main(["evalset", "--world", str(many_rooms), "--out", str(out), "--split-by", "sequence", "--num", "3"]) == 0
    assert evalset_split(out) == {"split_by": "sequence", "val_fraction": 0.05, "test_fraction": 0.05}
    assert len(load_evalset(out)) == 3 and "sequence split" in capsys.readouterr().out
    # an evaluation set written before the split was recorded reads as no recorded rule
    (tmp_path / "old.json").write_text('{"format": "sceneadapt-evalset", "version": 1, "config": {"seed": 0}, "entries": []}')
    assert evalset_split(tmp_path / "old.json") == {} and load_evalset(tmp_path / "old.json") == []
    bad = tmp_path / "w"
    shutil.copytree(many_rooms, bad, copy_function=os.link, symlinks=True)
    (bad / "trumans" / "train_rooms.txt").write_text("room_a\n")
    (bad / "trumans" / "test_rooms.txt").write_text(f"{held_out_room()}\n")
    assert main(["evalset", "--world", str(bad), "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("trumans/train_rooms.txt: room 'room_0' of scene_list.npy is listed in none of train_rooms.txt, "
                        "val_rooms.txt, test_rooms.txt (and 9 more)") and "\n" not in err
    assert not (tmp_path / "x.json").exists()


def test_the_embedded_world_lists_its_held_out_rooms(tmp_path):
    """A world of AUTO_MIN_ROOMS or more rooms writes {train,val,test}_rooms.txt (10% val, 10% test), which
    the rule then reads (source "files"); a smaller world writes none and drops stale lists."""
    from sceneadapt.datamodules.synthetic.world import ROOM_FRACTIONS, write_room_split

    rooms = [f"room_{i:03d}" for i in range(40)]
    np.save(tmp_path / "scene_list.npy", np.array(rooms))
    counts = write_room_split(tmp_path)
    assert sum(counts.values()) == 40 and counts["val"] >= 2 and counts["test"] >= 2
    rule = split_rule(tmp_path, rooms)
    assert rule.by == "room" and rule.source == "files"
    assert rule.rooms == room_hash_split(rooms, *ROOM_FRACTIONS)
    assert (tmp_path / "test_rooms.txt").read_text().split() == rule.rooms_of("test")
    np.save(tmp_path / "scene_list.npy", np.array(rooms[:2]))
    assert write_room_split(tmp_path) == {} and not any((tmp_path / f"{s}_rooms.txt").exists() for s in SPLITS)
