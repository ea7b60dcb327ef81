"""to_video: frames decoded back (imageio) have the expected size and count, show the skeleton's
colours, the scene footprint and red colliding joints; bad input leaves no file."""

from __future__ import annotations

import imageio.v3 as iio
import numpy as np
import pytest

from sceneadapt.errors import InputError
from sceneadapt.export import colliding_joints, to_video
from sceneadapt.export.video import _SHADE0, CHAIN_RGB, COLLISION_RGB, PALETTE, render_frames
from sceneadapt.scene import OccupancyGrid


def _count(frame: np.ndarray, rgb, tol: int) -> int:
    return int((np.abs(frame[..., :3].astype(int) - np.array(rgb)).max(-1) <= tol).sum())


@pytest.fixture(scope="module")
def clip(hml_sample) -> np.ndarray:
    return np.load(hml_sample / "new_joints" / "012314.npy")[:40]


@pytest.fixture(scope="module")
def room(clip) -> OccupancyGrid:
    """A box the clip walks into: 0.6 x 1.2 x 0.6 m around the pelvis of frame 30."""
    occ = np.zeros((80, 40, 80), dtype=bool)
    cx, cz = clip[30, 0, 0], clip[30, 0, 2]
    origin = np.array([cx - 2.0, 0.0, cz - 2.0])
    occ[34:46, 0:24, 34:46] = True
    return OccupancyGrid(occ, origin=origin, spacing=[0.05, 0.05, 0.05])


@pytest.mark.parametrize("suffix,tol", [(".gif", 0), (".mp4", 40)])
def test_decoded_frames_show_the_skeleton(clip, tmp_path, suffix, tol):
    path = to_video(clip, tmp_path / f"clip{suffix}", size=(320, 240))
    frames = iio.imread(path, index=None)
    assert frames.shape[0] == len(clip)
    assert frames.shape[1:3] == (240, 320)
    for t in (0, len(clip) - 1):
        for rgb in CHAIN_RGB[:2] + CHAIN_RGB[3:]:  # the four coloured limb chains
            assert _count(frames[t], rgb, tol) > 10, (t, rgb)
        assert _count(frames[t], COLLISION_RGB, tol) == 0
    assert not np.array_equal(frames[0], frames[-1])  # it moves


def test_scene_footprint_and_collisions(clip, room, tmp_path):
    colliding = colliding_joints(clip, room)
    assert colliding[30].any() and not colliding[0].any()  # inside the box at 30, not at the start
    path = to_video(clip, tmp_path / "c.gif", scene=room, colliding=colliding, title="walks into a box")
    frames = iio.imread(path, index=None)
    assert _count(frames[30], COLLISION_RGB, 0) > 20
    assert _count(frames[0], COLLISION_RGB, 0) == 0
    shades = PALETTE[_SHADE0:_SHADE0 + 32]
    assert sum(_count(frames[30], s, 0) for s in shades) > 1000  # the box's footprint


def test_indexed_frames_and_camera_follows_root(clip):
    frames = render_frames(clip, size=(160, 160), indexed=True)
    assert frames[0].dtype == np.uint8 and frames[0].shape == (160, 160)
    # the pelvis stays near the picture centre even though the root travels
    travel = np.linalg.norm(clip[-1, 0, [0, 2]] - clip[0, 0, [0, 2]])
    assert travel > 0.5
    for f in (frames[0], frames[-1]):
        ys, xs = np.nonzero(f == 4 + 2)  # spine chain colour
        assert abs(xs.mean() - 80) < 30


def test_features_input_matches_joints(hml_sample, tmp_path):
    from sceneadapt.motion import joints_from_features

    feats = np.load(hml_sample / "new_joint_vecs" / "000612.npy")[:20]
    a = render_frames(joints_from_features(feats).numpy(), size=(96, 96), indexed=True)
    to_video(feats, tmp_path / "f.gif", size=(96, 96))
    b = iio.imread(tmp_path / "f.gif", index=None)
    assert len(b) == len(a) == 20
    np.testing.assert_array_equal(b[5][..., :3], PALETTE[a[5]])


def test_bad_input(clip, tmp_path):
    feats = np.zeros((10, 263), np.float32)
    feats[2, 5] = np.nan
    with pytest.raises(InputError, match=r"x\.mp4: features contain 1 NaN/inf"):
        to_video(feats, tmp_path / "x.mp4")
    with pytest.raises(InputError, match=r"\(T, 22, 3\)"):
        to_video(np.zeros((10, 3, 22)), tmp_path / "x.mp4")
    with pytest.raises(InputError, match="unsupported file type '.avi'"):
        to_video(clip, tmp_path / "x.avi")
    with pytest.raises(InputError, match="multiples of 16"):
        to_video(clip, tmp_path / "x.mp4", size=(100, 100))
    with pytest.raises(InputError, match="colliding mask must be"):
        to_video(clip, tmp_path / "x.mp4", colliding=np.zeros((3, 22), bool))
    (tmp_path / "f").write_text("")
    with pytest.raises(InputError, match="cannot create the output folder"):
        to_video(clip, tmp_path / "f" / "x.gif")
    assert [p.name for p in tmp_path.iterdir()] == ["f"]
