"""The embedded world: text clips survive the 263-d round trip, locomotion does
not skate, scene sequences never collide with their own room, files are byte-reproducible, the
token field parses, the real-format DataModules read the output, and bad CLI input is refused."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from sceneadapt.commands import main
from sceneadapt.datamodules.synthetic import write_world
from sceneadapt.datamodules.synthetic.actions import FAMILIES
from sceneadapt.datamodules.synthetic.captions import TEMPLATES, captions_for, tokens
from sceneadapt.datamodules.synthetic.layout import load_room_layout
from sceneadapt.datamodules.synthetic.lexicon import LEXICON
from sceneadapt.datamodules.synthetic.paths import ClearanceMap
from sceneadapt.datamodules.synthetic.skeleton_motion import target_bone_lengths
from sceneadapt.datamodules.synthetic.writer_hml import generate_clip
from sceneadapt.metrics.functional import foot_skating
from sceneadapt.motion import T2M_SKELETON, features_from_joints, joints_from_features
from sceneadapt.motion.kinematics import facing_direction
from sceneadapt.motion.quaternion import qbetween, qrot

POS_TAGS = {"VERB", "NOUN", "ADJ", "ADV", "DET", "ADP", "NUM", "PRON", "AUX", "CCONJ", "SCONJ", "PART", "INTJ"}


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("world")
    write_world(out, seed=3, size="tiny")
    return out


def _canonical(joints: np.ndarray) -> np.ndarray:
    """The reference canonicalisation (floor, frame-0 root x/z at 0, frame 0 facing +Z)."""
    pos = joints.astype(np.float64).copy()
    pos[..., 1] -= pos[..., 1].min()
    pos -= pos[0, 0] * np.array([1.0, 0.0, 1.0])
    fwd = facing_direction(pos[:1], T2M_SKELETON.face_joints, reference_hip_order=False)
    return qrot(qbetween(fwd, np.array([[0.0, 0.0, 1.0]]))[None], pos)


def test_families_bones_and_round_trip():
    assert len(FAMILIES) >= 30 and set(FAMILIES) == set(TEMPLATES)
    lengths = target_bone_lengths()
    parents = np.array(T2M_SKELETON.parents)
    for k, family in enumerate(sorted(FAMILIES)):
        clip, captions = generate_clip(family, seed=11, index=k, lengths=lengths)
        J = clip.joints
        assert 41 <= len(J) <= 197 and J.shape[1:] == (22, 3)
        bones = np.linalg.norm(J[:, 1:] - J[:, parents[1:]], axis=-1)
        np.testing.assert_allclose(bones, np.broadcast_to(lengths[1:], bones.shape), atol=1e-6)
        assert J[..., 1].min() > -1e-6 and J[:, 15, 1].min() > 0.8, family  # on the floor, head up
        feats = features_from_joints(J.astype(np.float32))
        rec = joints_from_features(feats).numpy()
        err = np.abs(rec - _canonical(J)[:-1]).max()
        assert err < 2e-3, (family, err)
        assert len(captions) >= 3 and len(set(captions)) == len(captions), family


def _angle(a, b, c):
    u, v = a - b, c - b
    cos = (u * v).sum(-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_natural_joint_limits():
    """Knees and elbows bend the natural way within human range (interior angle, degrees)."""
    lengths = target_bone_lengths()
    for family, gen in sorted(FAMILIES.items()):
        J = np.concatenate([gen(np.random.default_rng(k), 20, lengths).joints for k in range(3)])
        for hip, knee, ankle in ((1, 4, 7), (2, 5, 8)):
            assert 30.0 <= _angle(J[:, hip], J[:, knee], J[:, ankle]).min(), family
            across = J[:, 1] - J[:, 2]
            fwd = np.stack([-across[:, 2], np.zeros(len(J)), across[:, 0]], -1)
            fwd /= np.linalg.norm(fwd, axis=-1, keepdims=True)
            ahead = ((J[:, knee] - (J[:, hip] + J[:, ankle]) / 2) * fwd).sum(-1)
            assert ahead.min() > -0.08, family  # no backwards (hyper-extended) knee
        for sh, el, wr in ((16, 18, 20), (17, 19, 21)):
            assert 45.0 <= _angle(J[:, sh], J[:, el], J[:, wr]).min(), family


def test_locomotion_foot_skating_below_5_percent():
    lengths = target_bone_lengths()
    for k, family in enumerate(sorted(FAMILIES)):
        for rep in range(3):
            clip, _ = generate_clip(family, seed=5, index=100 * k + rep, lengths=lengths)
            if not clip.locomotion:
                continue
            rec = joints_from_features(features_from_joints(clip.joints.astype(np.float32)))
            ratio = float(foot_skating(rec[None])[0])
            assert ratio < 0.05, (family, ratio)


def test_every_caption_word_is_in_the_lexicon():
    lengths = target_bone_lengths()
    for k, family in enumerate(sorted(FAMILIES)):
        for rep in range(4):
            rng = np.random.default_rng([k, rep])
            clip = FAMILIES[family](rng, 20, lengths)
            for caption in captions_for(family, clip.slots, rng, n=len(TEMPLATES[family])):
                unknown = [w for w in re.findall(r"[a-z]+", caption.lower()) if w not in LEXICON]
                assert not unknown, (family, caption, unknown)
                assert "{" not in caption and "  " not in caption
    assert tokens("A man walks forward to the left.") == "a/DET man/NOUN walk/VERB forward/ADV to/ADP the/DET left/ADJ"


def test_humanml3d_layout_and_text_lines(world):
    hml = world / "humanml3d"
    ids = (hml / "all.txt").read_text().split()
    assert len(ids) >= 30
    splits = {s: set((hml / f"{s}.txt").read_text().split()) for s in ("train", "val", "test", "train_val")}
    assert splits["train"] | splits["val"] | splits["test"] == set(ids)
    assert not (splits["train"] & splits["test"]) and splits["train_val"] == splits["train"] | splits["val"]
    assert np.load(hml / "Mean.npy").shape == (263,) and (np.load(hml / "Std.npy") > 0).all()
    for clip_id in ids:
        vec = np.load(hml / "new_joint_vecs" / f"{clip_id}.npy")
        joints = np.load(hml / "new_joints" / f"{clip_id}.npy")
        assert vec.dtype == np.float32 and vec.shape[1] == 263 and 40 <= len(vec) <= 196
        np.testing.assert_allclose(joints_from_features(vec).numpy(), joints, atol=1e-5)
        lines = (hml / "texts" / f"{clip_id}.txt").read_text().splitlines()
        assert len(lines) >= 3
        for line in lines:
            caption, toks, start, end = line.split("#")
            assert caption and float(start) == 0.0 and float(end) == 0.0
            for tok in toks.split(" "):
                word, pos = tok.split("/")
                assert word.isalpha() and pos in POS_TAGS, tok


@pytest.mark.slow  # the full-room EDT of SDFGrid.from_occupancy takes ~5-20 s on 2 shared cores
def test_scene_sequences_clear_of_their_own_room(world):
    from sceneadapt.scene import OccupancyGrid, SDFGrid

    tr = world / "trumans"
    joints = np.load(tr / "human_joints.npy")
    flag, names = np.load(tr / "scene_flag.npy"), np.load(tr / "scene_list.npy")
    seg, fid, bad = np.load(tr / "seg_name.npy"), np.load(tr / "frame_id.npy"), np.load(tr / "bad_frames.npy")
    n = len(joints)
    assert joints.shape[1:] == (22, 3) and joints.dtype == np.float32
    assert seg.dtype.kind == "U" and names.dtype.kind == "U"
    assert len(seg) == len(fid) == len(flag) == len(bad) == n and bad.dtype == bool and flag.max() < len(names)
    assert (tr / "Scene_mesh" / f"{names[0]}.obj").is_file()
    layout = load_room_layout(tr)
    for s, name in enumerate(names):
        grid = OccupancyGrid.load(tr / "Scene" / f"{name}.npy")
        # a closed room: walls fill the scene volume around the interior, which is mostly free
        assert grid.occupancy.shape == (300, 100, 400) and 0.3 < grid.occupancy.mean() < 0.9
        assert grid.occupancy[[0, -1]].all() and grid.occupancy[:, :, [0, -1]].all()  # solid to the grid's faces
        # the column under a sequence's first pelvis has free space (rooms may be off-centre or L-shaped)
        x0, z0 = joints[flag == s][0, 0, [0, 2]]
        i, k = int((x0 - grid.origin[0]) / grid.spacing[0]), int((z0 - grid.origin[2]) / grid.spacing[2])
        assert not grid.occupancy[i, :, k].any()
        sdf = SDFGrid.from_occupancy(grid, "solid")
        d = sdf.query(torch.from_numpy(joints[flag == s]))
        collide = (d < -0.02).any(-1)  # CFR definition: any joint deeper than 2 cm
        assert not collide.any() and float(d.min()) > 0.0
        # walking out of the room means walking into geometry: past the interior's far x and z, beyond the grid
        box = max(layout[name].interior, key=lambda r: r[2])
        far_x = [box[2] + 0.2, 1.0, (box[1] + box[3]) / 2]
        box = max(layout[name].interior, key=lambda r: r[3])
        far_z = [(box[0] + box[2]) / 2, 1.0, box[3] + 0.2]
        out = torch.tensor([far_x, far_z, [0.0, 1.0, 4.5], [-3.5, 1.0, 0.0]])
        assert (sdf.query(out) < -0.02).all()
    # the walks stop (speed ~0) and move (> 0.5 m/s) within each sequence, at 30 fps, without skating
    grid = OccupancyGrid.load(tr / "Scene" / f"{names[0]}.npy")
    cmap = ClearanceMap.from_occupancy(grid.occupancy, (grid.origin[0], grid.origin[2]), float(grid.spacing[0]))
    stopped_near = []
    for name in np.unique(seg):
        seq = joints[seg == name]
        clean = ~bad[seg == name]
        assert float(foot_skating(torch.from_numpy(seq[clean][None]), fps=30)[0]) < 0.05
        root = seq[:, 0, [0, 2]]
        assert len(root) >= 392  # one 196-frame clip at 15 fps
        speed = np.linalg.norm(np.diff(root, axis=0), axis=-1) * 30
        assert (speed < 0.05).mean() > 0.05 and speed.max() > 0.5
        stopped_near.append(cmap.at(root[1:][speed < 0.05]).min())
    assert min(stopped_near) < 0.7  # some stops are right in front of furniture


def _in_place_action_frames(seq: np.ndarray) -> int:
    """Frames (30 fps) whose root stands and keeps its heading while a wrist moves > 0.5 m/s about it."""
    from sceneadapt.datamodules.synthetic.writer_trumans import body_yaw

    speed = np.linalg.norm(np.diff(seq[:, 0, [0, 2]], axis=0), axis=-1) * 30
    turn = np.abs(np.diff(np.unwrap([body_yaw(p) for p in seq]))) * 30
    wrist = np.linalg.norm(np.diff(seq[:, [20, 21]] - seq[:, :1], axis=0), axis=-1).max(-1) * 30
    return int(((speed < 0.05) & (turn < 0.1) & (wrist > 0.5)).sum())


def test_scene_sequences_hold_in_place_actions(world):
    """Goals' pauses hold in-place actions (writer_trumans.SCENE_ACTIONS), not only walks and turns:
    the walks-only corpus made scene guidance push in-place texts into travel (RESULTS.md)."""
    tr = world / "trumans"
    joints, seg = np.load(tr / "human_joints.npy"), np.load(tr / "seg_name.npy")
    frames = [_in_place_action_frames(joints[seg == name]) for name in np.unique(seg)]
    assert sum(frames) > 10  # the tiny world: 74 frames (walks and turns alone: 0)


def test_splice_action_is_placed_on_the_pause_and_continuous():
    from sceneadapt.datamodules.synthetic.writer_trumans import FPS, MIN_CLEARANCE, body_yaw, splice_action

    L = target_bone_lengths()
    wave = FAMILIES["wave"](np.random.default_rng(0), FPS, L).joints  # at the origin, its own heading
    assert _in_place_action_frames(wave) > 10
    rest = FAMILIES["stand"](np.random.default_rng(5), FPS, L).joints[0] + np.array([1.0, 0.0, -0.5])
    assert abs(np.angle(np.exp(1j * (body_yaw(rest) - body_yaw(wave[0]))))) > 0.3  # another heading
    J = np.repeat(rest[None], len(wave) + 40, 0)
    open_floor = ClearanceMap.from_occupancy(np.zeros((200, 4, 200), bool), (-5.0, -5.0), 0.05)
    out = splice_action(J, 20, wave, open_floor)
    part = out[20:20 + len(wave)]
    np.testing.assert_allclose(part[0], rest, atol=1e-6)  # starts and ends on the pause's pose
    np.testing.assert_allclose(part[-1], rest, atol=1e-6)
    # continuous: no joint steps further per frame than the action itself does (its quick arm raise)
    assert np.abs(np.diff(out, axis=0)).max() <= np.abs(np.diff(wave, axis=0)).max() + 0.01
    mid = len(wave) // 2
    assert np.linalg.norm(part[mid, 0, [0, 2]] - rest[0, [0, 2]]) < 0.02  # on the pause's spot
    assert abs(np.angle(np.exp(1j * (body_yaw(part[mid]) - body_yaw(rest))))) < 0.05  # facing its way
    assert _in_place_action_frames(out) > 10
    # an action that would reach into geometry is left out: here the spot lies outside the map (clearance 0)
    far = J + np.array([20.0, 0.0, 0.0])
    assert splice_action(far, 20, wave, open_floor) is far and MIN_CLEARANCE > 0


def test_datamodules_read_the_world(world):
    from sceneadapt.datamodules.humanml3d import HumanML3DDataModule

    dm = HumanML3DDataModule(str(world / "humanml3d"), batch_size=4, text_encoder="hash",
                             cache_dir=str(world / "cache_hml"))
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["motion"].shape == (4, 196, 263) and torch.isfinite(batch["motion"]).all()


def _hash_tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and "cache" not in str(p.relative_to(root))}


def test_same_seed_byte_identical(world, tmp_path):
    again = tmp_path / "again"
    assert main(["synth", str(again), "--seed", "4", "--size", "tiny", "--no-progress"]) == 0
    assert _hash_tree(again) != _hash_tree(world)  # another seed, another world
    (again / "humanml3d" / "texts" / "999999.txt").write_text("stale#stale/NOUN#0.0#0.0\n")
    (again / "trumans" / "Scene" / "room_042.npy").write_bytes(b"stale")
    # two writer processes (the fixture's world was written in one): the same bytes
    assert main(["synth", str(again), "--seed", "3", "--size", "tiny", "--no-progress", "--overwrite",
                 "--workers", "2"]) == 0
    a, b = _hash_tree(world), _hash_tree(again)
    assert a == b and len(a) > 100  # byte-identical, stale files of the old world removed


@pytest.mark.parametrize("argv, fault", [
    (["--size", "huge"], "--size"), (["--seed", "-1"], "--seed"), (["--seed", "x"], "--seed"),
    (["--workers", "0"], "--workers"), (["--workers", "two"], "--workers")])
def test_bad_arguments_exit_2_and_write_nothing(tmp_path, capsys, argv, fault):
    out = tmp_path / "w"
    assert main(["synth", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fault in err[0]
    assert not out.exists()


def test_refuses_a_file_or_a_non_empty_world(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["synth", str(f), "--size", "tiny"]) == 2
    assert "not a folder" in capsys.readouterr().err
    (tmp_path / "w" / "humanml3d").mkdir(parents=True)
    (tmp_path / "w" / "humanml3d" / "keep.txt").write_text("mine")
    assert main(["synth", str(tmp_path / "w"), "--size", "tiny"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "w").rglob("*")) == ["humanml3d", "keep.txt"]


@pytest.mark.slow  # builds the room's SDF cache
def test_trumans_datamodule_reads_the_world(world):
    from sceneadapt.datamodules.trumans import TrumansDataModule

    dm = TrumansDataModule(str(world / "trumans"), normalizer=str(world / "humanml3d"), batch_size=2,
                           cache_dir=str(world / "cache_trumans"), val_fraction=0.0, test_fraction=0.0)
    dm.setup("fit")
    assert dm.stats["clips"] >= 1 and dm.stats["short_sequences"] == 0
    batch = next(iter(dm.train_dataloader()))
    assert batch["motion"].shape[1:] == (196, 263) and batch["scene"].shape[1:] == (1, 24, 24, 24)
    assert bool(batch["has_scene"].all())
