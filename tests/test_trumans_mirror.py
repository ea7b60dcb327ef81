"""Mirror augmentation of the TRUMANS training clips (datamodules/augment.py): the mirrored clip's joints
are the mirror of the original's, its grid the mirrored room's (the original grid flipped where the
frames agree), a collision-free clip stays collision-free, val and test are never mirrored."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from fixtures_trumans import shared_trumans_fixture

from sceneadapt.datamodules.augment import MIRROR_SUFFIX, MirroredClips, mirror_sdf, mirrored_grid
from sceneadapt.datamodules.trumans import TrumansClips, TrumansDataModule
from sceneadapt.errors import InputError
from sceneadapt.metrics.scene import frame_collisions
from sceneadapt.motion import joints_from_features, mirror
from sceneadapt.scene import LocalGridSpec, OccupancyGrid, SDFGrid, to_world

ALL_TRAIN = dict(val_fraction=0.0, test_fraction=0.0)


@pytest.fixture(scope="module")
def fixture(tmp_path_factory):
    return shared_trumans_fixture(tmp_path_factory)


@pytest.fixture(scope="module")
def dm(fixture) -> TrumansDataModule:
    m = TrumansDataModule(str(fixture.root), clip_frames=60, clip_stride=100, mirror_prob=1.0, shuffle=False, **ALL_TRAIN)
    m.setup()
    return m


def placed(item: dict, normalizer) -> tuple[torch.Tensor, torch.Tensor]:
    """(canonical, world) joints (T, 22, 3) of a sample, placed with its own start pose."""
    canon = joints_from_features(normalizer.denormalize(item["motion"]), abs_root=True).double()
    pose = [item[k].double() for k in ("start_xz", "start_heading", "start_scale", "start_floor")]
    return canon, to_world(canon, *pose)


def joints_in_occupied_cells(canon: torch.Tensor, grid: torch.Tensor, spec: LocalGridSpec) -> int:
    lo = torch.tensor([e[0] for e in spec.extent], dtype=torch.float64)
    side = torch.tensor([(e[1] - e[0]) / n for e, n in zip(spec.extent, spec.shape)], dtype=torch.float64)
    idx = ((canon - lo) / side).floor().long()
    inside = ((idx >= 0) & (idx < torch.tensor(spec.shape))).all(-1)
    return int(grid[idx[inside][:, 0], idx[inside][:, 1], idx[inside][:, 2]].sum())


def mirrored_room(sdf_room: str, fixture) -> SDFGrid:
    """The x-mirrored room built independently: its occupancy flipped along x (the Scene/ grid's x samples
    are symmetric about 0, so the flipped array is the mirrored room in the same layout)."""
    occ = OccupancyGrid.load(fixture.root / "Scene" / f"{sdf_room}.npy")
    assert np.allclose(occ.origin[0], -(occ.origin[0] + (occ.shape[0] - 1) * occ.spacing[0]))
    return SDFGrid.from_occupancy(OccupancyGrid(occ.occupancy[::-1].copy(), occ.origin, occ.spacing), "solid")


def test_mirrored_clip_is_the_mirror_of_the_original(dm, fixture):
    ds = dm.dataset("train")
    assert isinstance(ds, MirroredClips) and len(ds) == len(ds.base) >= 8
    raw = np.load(fixture.root / "human_joints.npy")[:, :22].astype(np.float64)
    starts = dict(zip([s.seg_name for s in fixture.sequences], fixture.starts))
    rooms = {}
    for i in range(len(ds)):
        orig, mirr = ds.base[i], ds[i]
        assert mirr["name"] == orig["name"] + MIRROR_SUFFIX and mirr["scene_name"] == orig["scene_name"] + MIRROR_SUFFIX
        # the mirrored start pose is the original's mirrored: origin (-x0, z0), heading -θ
        np.testing.assert_allclose(mirr["start_xz"].numpy(), orig["start_xz"].numpy() * [-1, 1], atol=1e-5)
        assert float(mirr["start_heading"]) == pytest.approx(-float(orig["start_heading"]), abs=1e-4)
        # joints: placed with its own pose, the mirrored clip is mirror(the 15 fps world joints); the
        # T2M target's left and right bones differ by up to 7 mm, which retargeting the swapped body shows
        seg, frame = orig["name"].split("@")
        expected = mirror(torch.from_numpy(raw[starts[seg] + int(frame):][: 2 * 60 : 2]))
        canon_o, world_o = placed(orig, dm.normalizer)
        canon_m, world_m = placed(mirr, dm.normalizer)
        assert float((world_m - expected).norm(dim=-1).max()) < 0.025
        assert float((world_m - mirror(world_o)).norm(dim=-1).max()) < 0.03
        # grid: exactly the mirrored room's, in the mirrored clip's canonical frame
        room = orig["scene_name"]
        rooms.setdefault(room, mirrored_room(room, fixture))
        pose = [mirr[k].double() for k in ("start_xz", "start_heading", "start_scale", "start_floor")]
        want = dm.grid_spec.grid(rooms[room], *pose)
        assert torch.equal(mirr["scene"][0], want), mirr["name"]
        # ... which is the original grid flipped along x up to the small scale and floor change
        assert (mirr["scene"][0] == orig["scene"][0].flip(0)).float().mean() > 0.96
        # collision-free stays collision-free: in the mirrored room (the DataModule's SDF for the name) and
        # in the mirrored grid
        sdf_m = dm.sdf(mirr["scene_name"])
        assert torch.equal(sdf_m.values, rooms[room].values) or torch.allclose(sdf_m.values, rooms[room].values, atol=1e-5)
        assert int(frame_collisions(world_o[None].float(), [dm.sdf(room)]).colliding.sum()) == 0
        assert int(frame_collisions(world_m[None].float(), [sdf_m]).colliding.sum()) == 0
        assert joints_in_occupied_cells(canon_o, orig["scene"][0], dm.grid_spec) == 0
        assert joints_in_occupied_cells(canon_m, mirr["scene"][0], dm.grid_spec) == 0
        assert int(orig["scene"].sum()) > 0  # the rooms' boxes are in view: the checks are not vacuous


@pytest.mark.parametrize("extent", [None, [-3.0, 4.4, 0.0, 2.4, -4.0, 4.8]])
def test_mirrored_grid_is_the_flip_when_the_frames_agree(dm, extent):
    """Same scale and floor: on a symmetric x extent the mirrored grid is the original flipped along x; on
    an asymmetric one it is the mirrored room's grid all the same (queried, not resampled)."""
    spec = LocalGridSpec.from_flat_extent(extent, shape=(24, 24, 24))
    sdf = dm.sdf("room_a")
    origin = torch.tensor([[0.0, 1.0], [0.5, -2.0], [-1.0, 0.3]], dtype=torch.float64)
    heading = torch.tensor([0.3, -2.0, 1.2], dtype=torch.float64)
    got = mirrored_grid(spec, sdf, origin, heading)
    want = spec.grid(mirror_sdf(sdf), origin * torch.tensor([-1.0, 1.0], dtype=torch.float64), -heading)
    assert torch.equal(got, want) and got.sum() > 0
    if extent is None:
        assert torch.equal(got, spec.grid(sdf, origin, heading).flip(-3))


def test_val_and_test_are_never_mirrored_and_the_cache_is_reused(dm, fixture):
    m = TrumansDataModule(str(fixture.root), clip_frames=60, clip_stride=100, mirror_prob=0.5, val_fraction=0.5,
                          test_fraction=0.5, normalizer=dm.normalizer.to_dict())
    m.setup()
    assert type(m.dataset("val")) is TrumansClips and type(m.dataset("test")) is TrumansClips
    assert len(m.mirrors["source"]) == 0  # no training clips, nothing mirrored
    again = TrumansDataModule(str(fixture.root), clip_frames=60, clip_stride=100, mirror_prob=0.5, shuffle=False, **ALL_TRAIN)
    again.setup()
    np.testing.assert_array_equal(again.mirrors["grid"], dm.mirrors["grid"])
    torch.manual_seed(0)
    names = [again.dataset("train")[i]["name"] for i in range(len(dm.splits["train"]))]
    assert 0 < sum(n.endswith(MIRROR_SUFFIX) for n in names) < len(names)
    off = TrumansDataModule(str(fixture.root), clip_frames=60, clip_stride=100, **ALL_TRAIN)
    off.setup()
    assert off.mirrors is None and type(off.dataset("train")) is TrumansClips
    with pytest.raises(InputError, match="mirror_prob: must be in"):
        TrumansDataModule(str(fixture.root), mirror_prob=1.5)
