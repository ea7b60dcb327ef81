"""TrumansDataModule on the tiny TRUMANS-layout fixture: batch contract, 15 fps clips, clip counts and
skips, canonical frame and world placement, local grids, cache, normalisation sources, bad input."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch
from fixtures_trumans import DEFAULT_SEQUENCES, SequenceSpec, shared_trumans_fixture, write_trumans_fixture

from sceneadapt.datamodules.batch import check_batch
from sceneadapt.datamodules.trumans import TrumansDataModule, clip_offsets, hash_split, resolve_normalizer
from sceneadapt.datamodules.trumans_release import body_heading
from sceneadapt.errors import InputError
from sceneadapt.io import cache_dir_for
from sceneadapt.motion import Normalizer, joints_from_features
from sceneadapt.scene import local_cell_centres, to_world

ALL_TRAIN = dict(val_fraction=0.0, test_fraction=0.0)


def CACHE(src) -> str:  # noqa: N802
    return str(cache_dir_for("trumans", src.root))


@pytest.fixture(scope="module")
def fixture(tmp_path_factory):
    return shared_trumans_fixture(tmp_path_factory)


@pytest.fixture(scope="module")
def dm(fixture) -> TrumansDataModule:
    m = TrumansDataModule(str(fixture.root), batch_size=3, shuffle=False, **ALL_TRAIN)
    m.setup()
    return m


def linked_copy(src: Path, dst: Path, sequences: list[SequenceSpec]) -> Path:
    """A new fixture with other sequences, sharing the scenes (hard links keep size + mtime, so the
    SDF cache of ``src`` applies: pass ``cache_dir=CACHE(src)``)."""
    write_trumans_fixture(dst, sequences=sequences, bad_frames=None, scenes=False)
    for f in (src / "Scene").glob("*.npy"):
        os.link(f, dst / "Scene" / f.name)
    return dst


def test_clip_offsets_use_one_extra_frame():
    assert clip_offsets(196, 196, 196) == []  # 196 frames give only 195 features
    assert clip_offsets(197, 196, 196) == [0]
    assert clip_offsets(400, 196, 196) == [0, 196]
    assert clip_offsets(400, 196, 100) == [0, 100, 200]


def test_batch_contract_and_shapes(dm):
    batch = next(iter(dm.train_dataloader()))
    check_batch(batch)
    assert batch["motion"].shape == (3, 196, 263) and batch["scene"].shape == (3, 1, 24, 24, 24)
    assert batch["has_scene"].all() and (batch["lengths"] == 196).all()
    assert batch["text"] == [""] * 3 and batch["tokens"] == [""] * 3
    assert batch["text_emb"].shape == (3, 384) and not batch["text_emb"].any()
    assert batch["start_xz"].shape == (3, 2) and batch["start_heading"].shape == (3,)
    assert set(batch["scene_name"]) <= {"room_a", "room_b"}
    assert set(np.unique(batch["scene"].numpy())) <= {0.0, 1.0}


def test_clip_counts_short_and_bad_skips(dm):
    # 420 -> 210 frames: 1 clip; 800 -> 400: 2 clips (seq_walk_a1's second touches bad 1000..1009);
    # 200 -> 100: shorter than a clip
    assert dm.stats == {"sequences": 4, "short_sequences": 1, "bad_clips": 1, "nonfinite_clips": 0, "clips": 4}
    names = sorted(f"{s}@{f}" for s, f in zip(dm.arrays["seg_name"], dm.arrays["frame_id"]))
    assert names == ["seq_walk_a0@0", "seq_walk_a1@0", "seq_walk_b0@0", "seq_walk_b0@392"]


def test_15fps_canonical_frame_and_world_placement(dm, fixture):
    """Recovered joints, placed with (start_xz, start_heading), are the 15 fps world joints; frame 0 is
    the canonical origin facing +Z."""
    raw = np.load(fixture.root / "human_joints.npy")[:, :22]
    starts = dict(zip([s.seg_name for s in fixture.sequences], fixture.starts))
    ds = dm.dataset("train")
    for i in range(len(ds)):
        item = ds[i]
        feats = dm.normalizer.denormalize(item["motion"])
        assert feats.shape == (196, 263)
        assert float(feats[0, 0]) == 0 and float(feats[0, 1]) == 0 and float(feats[0, 2]) == 0  # abs root at origin
        canon = joints_from_features(feats, abs_root=True).double()
        assert abs(body_heading(canon[:1].numpy())[0]) < 1e-4  # faces +Z
        seg, frame = item["name"].split("@")
        first = starts[seg] + int(frame)
        expected = raw[first : first + 2 * 196 : 2]  # 30 -> 15 fps, T-1 = 196 feature frames
        world = to_world(canon, item["start_xz"].double(), item["start_heading"].double())
        np.testing.assert_allclose(world.numpy(), expected, atol=2e-3)
        np.testing.assert_allclose(item["start_xz"].numpy(), raw[first, 0, [0, 2]], atol=1e-6)


def test_local_grid_shows_the_box_where_expected(fixture, tmp_path):
    """room_a's box x∈[1.2, 2.2], y∈[0, 0.8], z∈[1, 2]: from (0, 1.5) facing −X it is behind the body;
    from (0, 1.0) facing +Z it is to the left (+X in the canonical frame, T2M left = +X)."""
    root = linked_copy(fixture.root, tmp_path / "t", [
        SequenceSpec("facing_minus_x", "room_a", [(0.0, 1.5), (-2.0, 1.5)], 100),
        SequenceSpec("facing_plus_z", "room_a", [(0.0, 1.0), (0.0, 3.0)], 100),
    ])
    m = TrumansDataModule(str(root), clip_frames=40, clip_stride=200, cache_dir=CACHE(fixture), **ALL_TRAIN)
    m.setup()
    centres = local_cell_centres()  # (24, 24, 24, 3) canonical

    def occupied(k: int, p: tuple[float, float, float]) -> bool:
        idx = torch.argmin(((centres - torch.tensor(p, dtype=torch.float64)) ** 2).sum(-1)).item()
        return bool(m.arrays["grid"][k].reshape(-1)[idx])

    seg = list(m.arrays["seg_name"])
    a, b = seg.index("facing_minus_x"), seg.index("facing_plus_z")
    assert m.arrays["start_heading"][a] == pytest.approx(-np.pi / 2, abs=1e-3)
    assert m.arrays["start_heading"][b] == pytest.approx(0.0, abs=1e-3)
    assert occupied(a, (0.0, 0.4, -1.7)) and not occupied(a, (0.0, 0.4, 1.7))
    assert not occupied(a, (0.0, 1.2, -1.7))  # above the 0.8 m box
    assert occupied(b, (1.7, 0.4, 0.5)) and not occupied(b, (-1.7, 0.4, 0.5))
    # the whole grid agrees with the world occupancy sampled at the placed cell centres
    for k in (a, b):
        world = to_world(centres, torch.tensor(m.arrays["start_xz"][k]).double(), torch.tensor(float(m.arrays["start_heading"][k])).double())
        inside = m.occupancy("room_a").occupied_at(world.numpy())
        assert (m.arrays["grid"][k] >= inside).all()  # every occupied world sample shows up


def test_second_setup_loads_the_cache(dm, fixture):
    again = TrumansDataModule(str(fixture.root), **ALL_TRAIN)
    again.setup()
    assert again.loaded_from_cache and again.stats == dm.stats
    for k, v in dm.arrays.items():
        assert np.array_equal(again.arrays[k], v), k
    with np.load(dm.cache_path(), allow_pickle=False) as z:  # pickle-free
        assert "features" in z.files
    other = TrumansDataModule(str(fixture.root), clip_stride=100, **ALL_TRAIN)
    assert other.cache_path() != dm.cache_path()
    assert not list(dm.cache_path().parent.glob(".*.tmp"))  # nothing half-written left behind


def test_normalizer_sources_agree(dm, fixture, tmp_path):
    norm = Normalizer(np.linspace(-1, 1, 263), np.linspace(0.5, 2, 263))
    norm.save(tmp_path / "stats")
    np.savez(tmp_path / "stats.npz", **norm.to_dict())
    for spec in (norm.to_dict(), str(tmp_path / "stats"), str(tmp_path / "stats.npz")):
        got = resolve_normalizer(spec)
        assert np.array_equal(got.mean, norm.mean) and np.array_equal(got.std, norm.std)
    m = TrumansDataModule(str(fixture.root), normalizer=str(tmp_path / "stats"), **ALL_TRAIN)
    m.setup()
    raw = m.arrays["features"][m.splits["train"][0]]
    assert torch.allclose(m.dataset("train")[0]["motion"], torch.from_numpy((raw - norm.mean) / norm.std), atol=1e-5)
    with pytest.raises(InputError, match="Mean.npy: file not found"):
        resolve_normalizer(str(tmp_path))


def test_split_files_and_hash_split(fixture, tmp_path, dm):
    m = TrumansDataModule(str(fixture.root), normalizer=dm.normalizer.to_dict(), val_fraction=0.5, test_fraction=0.5)
    m.setup()
    assert len(m.splits["train"]) == 0 and len(m.splits["val"]) + len(m.splits["test"]) == 4
    root = linked_copy(fixture.root, tmp_path / "s", DEFAULT_SEQUENCES)
    (root / "train.txt").write_text("seq_walk_a0\nseq_walk_b0\n")
    (root / "val.txt").write_text("seq_walk_a1\n")
    m = TrumansDataModule(str(root), cache_dir=CACHE(fixture))
    m.setup()
    assert sorted(m.arrays["seg_name"][m.splits["train"]]) == ["seq_walk_a0", "seq_walk_b0", "seq_walk_b0"]
    assert list(m.arrays["seg_name"][m.splits["val"]]) == ["seq_walk_a1", "seq_walk_a1"]
    assert len(m.splits["test"]) == 0
    with pytest.warns(UserWarning, match="the test split has no clips"):
        assert len(m.test_dataloader()) == 0
    # preprocessing one split gives that split's clips of the full preprocessing, and only them
    only = TrumansDataModule(str(root), cache_dir=CACHE(fixture), normalizer=dm.normalizer.to_dict(), preprocess_split="val")
    only.setup()
    assert len(only.splits["train"]) == 0 and list(only.arrays["seg_name"]) == ["seq_walk_a1", "seq_walk_a1"]
    np.testing.assert_array_equal(only.arrays["features"], m.arrays["features"][m.splits["val"]])
    np.testing.assert_array_equal(only.arrays["grid"], m.arrays["grid"][m.splits["val"]])
    assert only.cache_path() != m.cache_path() and only.stats["sequences"] == 1
    with pytest.raises(InputError, match="preprocess_split"):
        TrumansDataModule(str(root), preprocess_split="tests")
    empty = TrumansDataModule(str(fixture.root), normalizer=dm.normalizer.to_dict(), val_fraction=1.0)
    with pytest.raises(InputError, match="the train split has no clips"):
        empty.train_dataloader()


def test_hash_split_keeps_augmented_copies_with_their_original():
    names = [f"2023-01-{i:02d}@seq{i}" for i in range(200)]
    splits = [hash_split(n, 0.2, 0.2) for n in names]
    assert [hash_split(n + "_augment", 0.2, 0.2) for n in names] == splits
    assert {"train", "val", "test"} == set(splits)


def test_bad_inputs_raise_one_line(fixture, tmp_path):
    root = linked_copy(fixture.root, tmp_path / "b", DEFAULT_SEQUENCES)
    np.save(root / "seg_name.npy", np.load(root / "seg_name.npy")[:-1])
    with pytest.raises(InputError, match=r"seg_name.npy: has 2219 frames but human_joints.npy has 2220"):
        TrumansDataModule(str(root), cache_dir=CACHE(fixture)).setup()
    np.save(root / "seg_name.npy", np.load(fixture.root / "seg_name.npy"))
    np.save(root / "scene_flag.npy", np.load(root / "scene_flag.npy") + 1)
    with pytest.raises(InputError, match=r"scene_flag.npy: frame 1220 has scene index 2, past scene_list.npy"):
        TrumansDataModule(str(root), cache_dir=CACHE(fixture)).setup()


# Bodies of other proportions, walking past (and into) room_a's boxes: the features retarget them to the
# T2M skeleton, which scales the trajectory; the scene must go through the same transform.
SCALED = [SequenceSpec("seq_small", "room_a", [(1.7, -1.5), (1.7, 2.6), (0.6, 2.6), (0.6, -1.5)], 430, speed=1.0,
                       body_scale=0.85),
          SequenceSpec("seq_tall", "room_a", [(-2.2, -3.3), (-0.8, -3.3), (-0.8, -1.6), (-2.2, -1.6)], 430, speed=0.9,
                       body_scale=1.15)]


def test_registration_holds_on_bodies_of_any_proportions(tmp_path):
    """The DataModule's features, recovered and placed back with the clip's start pose and its recorded
    scale and floor (docs/scene.md, "Registration"), land within 2 cm of the raw joints on every frame,
    and every clip collides with its own scene on exactly the frames the raw clip does."""
    from sceneadapt.metrics.scene import frame_collisions

    fx = write_trumans_fixture(tmp_path / "tr", sequences=SCALED, bad_frames=None)
    dm = TrumansDataModule(str(fx.root), batch_size=4, cache_dir=CACHE(fx))
    raw = np.load(fx.root / "human_joints.npy")[:, :22].astype(np.float64)
    starts = dict(zip([s.seg_name for s in SCALED], fx.starts))
    sdf = dm.sdf("room_a")
    ds = dm.dataset("train")
    assert len(ds) >= 2
    scales, hits = [], 0
    for i in range(len(ds)):
        item = ds[i]
        canon = joints_from_features(dm.normalizer.denormalize(item["motion"]), abs_root=True).double()
        seg, frame = item["name"].split("@")
        first = starts[seg] + int(frame)
        expected = torch.from_numpy(raw[first : first + 2 * 196 : 2])
        pose = (item["start_xz"].double(), item["start_heading"].double(), item["start_scale"].double(),
                item["start_floor"].double())
        world = to_world(canon, *pose)
        err = (world - expected).norm(dim=-1).max()
        assert float(err) < 0.02, f"{item['name']}: {float(err):.4f} m"
        unscaled = to_world(canon, pose[0], pose[1])  # the earlier placement, without scale and floor
        assert float((unscaled - expected).norm(dim=-1).max()) > 0.05
        got, want = frame_collisions(world[None].float(), [sdf]), frame_collisions(expected[None].float(), [sdf])
        assert torch.equal(got.colliding, want.colliding), item["name"]
        hits += int(want.colliding.sum())
        scales.append(float(item["start_scale"]))
    assert hits > 20  # the walks do run into the boxes: the comparison is not vacuous
    np.testing.assert_allclose(sorted(set(np.round(scales, 3))), [1 / 1.15, 1 / 0.85], atol=2e-3)
    # the local grid sees the box where the scaled motion meets it: the frames colliding in the world
    # collide with the canonical grid's occupied cells
    spec = dm.grid_spec
    item = ds[0]
    canon = joints_from_features(dm.normalizer.denormalize(item["motion"]), abs_root=True).double()
    occ = item["scene"][0]
    idx = ((canon[..., [0, 1, 2]] - torch.tensor([e[0] for e in spec.extent])) /
           torch.tensor([(e[1] - e[0]) / n for e, n in zip(spec.extent, spec.shape)])).floor().long()
    inside = ((idx >= 0) & (idx < torch.tensor(spec.shape))).all(-1)
    world = to_world(canon, item["start_xz"].double(), item["start_heading"].double(), item["start_scale"].double(),
                     item["start_floor"].double())
    deep = sdf.query(world.float()) < -0.1
    sel = deep & inside
    assert sel.any() and bool(occ[idx[sel][:, 0], idx[sel][:, 1], idx[sel][:, 2]].all())


def test_scene_that_does_not_contain_the_trajectory_is_refused(tmp_path):
    out = [SequenceSpec("seq_out", "room_a", [(0.0, -2.0), (3.4, -2.0), (3.4, 1.0)], 420)]
    fx = write_trumans_fixture(tmp_path / "tr", sequences=out, bad_frames=None)
    with pytest.raises(InputError, match=r"room_a\.npy.*does not contain sequence 'seq_out'.*frames \d+-\d+"):
        TrumansDataModule(str(fx.root), cache_dir=CACHE(fx)).setup()


def test_nonfinite_frames_skip_their_clip_with_a_count(fixture, tmp_path):
    """A NaN joint on a frame bad_frames.npy does not mark: its clip is skipped, counted and warned about."""
    root = linked_copy(fixture.root, tmp_path / "t", fixture.sequences)
    joints = np.load(root / "human_joints.npy")
    joints[fixture.starts[0] + 10, 3, 1] = np.nan  # inside seq_walk_a0's first clip
    (root / "human_joints.npy").unlink()
    np.save(root / "human_joints.npy", joints)
    clean = TrumansDataModule(str(linked_copy(fixture.root, tmp_path / "c", fixture.sequences)), cache_dir=CACHE(fixture))
    clean.setup()
    dm = TrumansDataModule(str(root), cache_dir=CACHE(fixture))
    with pytest.warns(UserWarning, match=r"human_joints\.npy: 1 clips skipped.*NaN"):
        dm.setup()
    assert dm.stats["nonfinite_clips"] == 1 and dm.stats["clips"] == clean.stats["clips"] - 1
