"""The TRUMANS release reader: layout, sequences, bad_frames forms, and bad inputs (one clear line)."""

from __future__ import annotations

import numpy as np
import pytest
from fixtures_trumans import DEFAULT_SEQUENCES, rest_pose, write_trumans_fixture

from sceneadapt.datamodules.trumans_release import TrumansRelease, body_heading
from sceneadapt.errors import InputError


@pytest.fixture()
def arrays_only(tmp_path):
    return write_trumans_fixture(tmp_path / "trumans", scenes=False)


def test_reads_layout_and_sequences(arrays_only):
    rel = TrumansRelease.open(arrays_only.root)
    total = sum(s.frames for s in DEFAULT_SEQUENCES)
    assert len(rel) == total and rel.joints.shape == (total, 24, 3)
    assert rel.body_joints(0, 5).shape == (5, 22, 3)
    seqs = rel.sequences()
    assert [s.seg_name for s in seqs] == [s.seg_name for s in DEFAULT_SEQUENCES]
    assert [len(s) for s in seqs] == [s.frames for s in DEFAULT_SEQUENCES]
    assert [rel.scene_list[s.scene_index] for s in seqs] == [s.scene for s in DEFAULT_SEQUENCES]
    assert rel.bad.sum() == 10 and rel.bad[1000:1010].all()


def test_bad_frames_mask_and_indices_agree(tmp_path):
    a = TrumansRelease.open(write_trumans_fixture(tmp_path / "a", scenes=False, bad_frames="indices").root)
    b = TrumansRelease.open(write_trumans_fixture(tmp_path / "b", scenes=False, bad_frames="mask").root)
    c = TrumansRelease.open(write_trumans_fixture(tmp_path / "c", scenes=False, bad_frames=None).root)
    assert np.array_equal(a.bad, b.bad) and a.bad.any() and not c.bad.any()


def test_same_segment_in_two_scenes_is_two_sequences(arrays_only):
    flag = np.load(arrays_only.root / "scene_flag.npy")
    flag[10:20] = 1 - flag[10:20]
    np.save(arrays_only.root / "scene_flag.npy", flag)
    seqs = TrumansRelease.open(arrays_only.root).sequences()
    assert [(s.start, s.stop) for s in seqs[:3]] == [(0, 10), (10, 20), (20, DEFAULT_SEQUENCES[0].frames)]


def test_body_heading_convention():
    pose = rest_pose()[None]  # faces +Z
    assert abs(body_heading(pose)[0]) < 1e-9
    h = 0.7  # rotate about +Y by h: forward (0, 0, 1) -> (sin h, 0, cos h)
    rot = np.array([[np.cos(h), 0, np.sin(h)], [0, 1, 0], [-np.sin(h), 0, np.cos(h)]])
    assert body_heading(pose @ rot.T)[0] == pytest.approx(h)


@pytest.mark.parametrize(
    "edit, file, fault",
    [
        (lambda r: np.save(r / "scene_flag.npy", np.where(np.arange(len(np.load(r / "scene_flag.npy"))) == 7, 5, np.load(r / "scene_flag.npy"))),
         "scene_flag.npy", "frame 7 has scene index 5, past scene_list.npy (2 scenes)"),
        (lambda r: np.save(r / "seg_name.npy", np.load(r / "seg_name.npy")[:-3]), "seg_name.npy", "frames but human_joints.npy has"),
        (lambda r: np.save(r / "human_joints.npy", np.zeros((5, 20, 3), np.float32)), "human_joints.npy", "J>=22"),
        (lambda r: (r / "frame_id.npy").unlink(), "frame_id.npy", "file not found"),
        (lambda r: np.save(r / "bad_frames.npy", np.array([1, 10**7])), "bad_frames.npy", "outside [0,"),
        (lambda r: np.save(r / "bad_frames.npy", np.zeros(7, bool)), "bad_frames.npy", "bool mask has 7 frames"),
        (lambda r: np.save(r / "seg_name.npy", np.array([{"a": 1}] * 2220, dtype=object), allow_pickle=True), "seg_name.npy", "pickled"),
    ],
)
def test_bad_inputs_name_file_and_fault(arrays_only, edit, file, fault):
    edit(arrays_only.root)
    with pytest.raises(InputError) as err:
        TrumansRelease.open(arrays_only.root)
    msg = str(err.value)
    assert file in msg and fault in msg and "\n" not in msg
