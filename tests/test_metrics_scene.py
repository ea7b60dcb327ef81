"""Scene metrics: hand-built known answers, batch-splitting invariance (hypothesis), 2-process DDP."""

from __future__ import annotations

import os
import socket

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from torchmetrics import MetricCollection

from sceneadapt.metrics.scene import CollisionFrameRatio, JointCollisionRatio, MeanMaxPenetration, PenetrationStats, frame_collisions, scene_metrics_per_clip
from sceneadapt.metrics.scene.functional import collision_frame_ratio, joint_collision_ratio, mean_max_penetration
from sceneadapt.scene import SDFGrid, voxelize

J = 22
TOP = 0.8  # y of the box top


def analytic_box_sdf() -> SDFGrid:
    """Exact SDF samples of the box [-1, 1] x [0, 0.8] x [-1, 1] on a 2 cm grid. Near the middle of the
    top face the SDF is linear in y, which trilinear interpolation reproduces exactly."""
    h = 0.02
    axes = [np.arange(-1.5, 1.5 + 1e-9, h), np.arange(-0.5, 1.5 + 1e-9, h), np.arange(-1.5, 1.5 + 1e-9, h)]
    p = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    q = np.abs(p - np.array([0.0, 0.4, 0.0])) - np.array([1.0, 0.4, 1.0])
    d = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
    return SDFGrid(torch.from_numpy(d.astype(np.float32)), torch.tensor([-1.5, -0.5, -1.5], dtype=torch.float64), torch.full((3,), h, dtype=torch.float64))


SDF = analytic_box_sdf()


def clip_with_depths(depths_per_frame: list[list[float]]) -> torch.Tensor:
    """(1, T, 22, 3): all joints 1 m above the box; frame t's first joints sunk to the given depths."""
    t = len(depths_per_frame)
    joints = torch.zeros(1, t, J, 3)
    joints[..., 0] = torch.linspace(-0.5, 0.5, J)
    joints[..., 1] = TOP + 1.0
    for f, depths in enumerate(depths_per_frame):
        for v, depth in enumerate(depths):
            joints[0, f, v, 1] = TOP - depth
    return joints


def test_five_cm_inside_collides_one_cm_does_not():
    five = clip_with_depths([[0.05]])
    one = clip_with_depths([[0.01]])
    assert collision_frame_ratio(five, SDF) == 1.0 and collision_frame_ratio(one, SDF) == 0.0
    assert mean_max_penetration(five, SDF) == pytest.approx(0.05, abs=1e-5)  # depth -d, not reduced by delta
    assert joint_collision_ratio(five, SDF) == pytest.approx(1 / J)
    # Also against a voxelised mesh box (the real path): 5 cm collides, 1 cm does not.
    box = trimesh.creation.box(extents=(2.0, TOP, 2.0))
    box.apply_translation((0, TOP / 2, 0))
    voxel_sdf = SDFGrid.from_occupancy(voxelize(box, 0.02))
    assert collision_frame_ratio(five, voxel_sdf) == 1.0 and collision_frame_ratio(one, voxel_sdf) == 0.0


def test_clip_touching_nothing_has_zero_everything():
    clip = clip_with_depths([[], [], [-0.3]])  # -0.3: 30 cm above the top
    metrics = [CollisionFrameRatio(), MeanMaxPenetration(), JointCollisionRatio()]
    for m in metrics:
        m.update(clip, SDF)
        assert m.compute() == 0.0 and m.compute().dtype == torch.float32
    stats = PenetrationStats()
    stats.update(clip, SDF)
    assert {k: float(v) for k, v in stats.compute().items()} == {"zr": 100.0, "p50": 0.0, "p90": 0.0}


def test_known_values_and_mask():
    # frame 0: free; 1: one joint 5 cm deep; 2: joints 10 and 5 cm deep; 3: 1 cm (within tolerance).
    clip = clip_with_depths([[], [0.05], [0.10, 0.05], [0.01]])
    coll = MetricCollection({"cfr": CollisionFrameRatio(), "mmp": MeanMaxPenetration(), "jcr": JointCollisionRatio()})
    coll.update(clip, SDF)
    out = coll.compute()
    assert out["cfr"] == pytest.approx(2 / 4)
    assert out["mmp"] == pytest.approx((0.05 + 0.10) / 2, abs=1e-5)
    assert out["jcr"] == pytest.approx((1 / J + 2 / J) / 2)
    stats = PenetrationStats()
    stats.update(clip, SDF)
    s = stats.compute()
    assert s["zr"] == pytest.approx(50.0) and s["p50"] == pytest.approx(0.075, abs=1e-5) and s["p90"] == pytest.approx(0.095, abs=1e-5)
    # Masking frame 2 out (padding) leaves 1 colliding of 3 valid frames.
    mask = torch.tensor([[True, True, False, True]])
    assert collision_frame_ratio(clip, SDF, mask) == pytest.approx(1 / 3)
    assert mean_max_penetration(clip, SDF, mask) == pytest.approx(0.05, abs=1e-5)
    # A larger tolerance drops the 5 cm joints.
    assert collision_frame_ratio(clip, SDF, delta=0.06) == pytest.approx(1 / 4)


def test_scene_metrics_per_clip_match_the_metrics():
    a = clip_with_depths([[], [0.05], [0.10, 0.05], [0.01]])
    b = clip_with_depths([[], [], [], []])
    per = scene_metrics_per_clip(torch.cat([a, b]), SDF)
    assert set(per) == {"cfr", "mmp", "jcr"} and per["cfr"].shape == (2,)
    torch.testing.assert_close(per["cfr"], torch.tensor([0.5, 0.0]))
    assert per["mmp"][0] == pytest.approx(float(mean_max_penetration(a, SDF)), abs=1e-6) and per["mmp"][1] == 0
    assert per["jcr"][0] == pytest.approx(float(joint_collision_ratio(a, SDF)), abs=1e-6) and per["jcr"][1] == 0


def test_per_clip_sdf_list_and_bad_arguments():
    far_sdf = SDFGrid(SDF.values + 10.0, SDF.origin, SDF.spacing)  # nothing is inside this one
    clip = clip_with_depths([[0.05], [0.05]])
    both = torch.cat([clip, clip])
    assert collision_frame_ratio(both, [SDF, far_sdf]) == pytest.approx(0.5)
    assert collision_frame_ratio(both, [SDF, SDF]) == 1.0
    with pytest.raises(ValueError, match="sequence of B = 2"):
        collision_frame_ratio(both, [SDF])
    with pytest.raises(ValueError, match=r"\(B, T, J, 3\)"):
        collision_frame_ratio(both[0], SDF)
    with pytest.raises(ValueError, match="mask must have shape"):
        collision_frame_ratio(both, SDF, torch.ones(2, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match="mask must be bool"):
        collision_frame_ratio(both, SDF, torch.ones(2, 2))
    with pytest.raises(ValueError, match="delta"):
        CollisionFrameRatio(delta=-1.0)


def random_batch(seed: int, b: int, t: int):
    g = torch.Generator().manual_seed(seed)
    joints = torch.rand(b, t, J, 3, generator=g) * torch.tensor([2.4, 1.2, 2.4]) - torch.tensor([1.2, 0.0, 1.2])
    mask = torch.rand(b, t, generator=g) > 0.2
    return joints, mask


def all_metrics():
    return [CollisionFrameRatio(), MeanMaxPenetration(), JointCollisionRatio(), PenetrationStats()]


def results(metrics) -> list[float]:
    out = []
    for m in metrics:
        r = m.compute()
        out += [float(v) for v in r.values()] if isinstance(r, dict) else [float(r)]
    return out


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), b=st.integers(2, 6), t=st.integers(1, 8), cut=st.data())
def test_invariant_to_batch_splitting(seed, b, t, cut):
    joints, mask = random_batch(seed, b, t)
    whole, split = all_metrics(), all_metrics()
    for m in whole:
        m.update(joints, SDF, mask)
    k = cut.draw(st.integers(1, b - 1))
    for m in split:
        m.update(joints[:k], SDF, mask[:k])
        m.update(joints[k:], SDF, mask[k:])
    np.testing.assert_allclose(results(split), results(whole), rtol=1e-6, atol=1e-7)
    fc = frame_collisions(joints, SDF, mask)
    assert results(whole)[0] == pytest.approx(float(fc.colliding.sum()) / max(int(mask.sum()), 1))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, port: int, out_dir: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        joints, mask = random_batch(7, 5, 6)
        metrics = all_metrics()
        # Uneven shards (3 + 2 clips) so that the "cat" state has different lengths per rank.
        sl = slice(0, 3) if rank == 0 else slice(3, 5)
        for m in metrics:
            m.update(joints[sl], SDF, mask[sl])
        values = results(metrics)  # compute() syncs across the two processes
        np.save(os.path.join(out_dir, f"rank{rank}.npy"), np.array(values))
    finally:
        dist.destroy_process_group()


@pytest.mark.ddp
@pytest.mark.slow  # ~30 s on the shared 2-core machine: two spawned interpreters import torch
def test_two_process_ddp_reduction(tmp_path):
    mp.start_processes(_ddp_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True, start_method="spawn")
    joints, mask = random_batch(7, 5, 6)
    single = all_metrics()
    for m in single:
        m.update(joints, SDF, mask)
    expected = results(single)
    assert expected[0] > 0  # the random batch does collide, so the check has teeth
    for rank in (0, 1):
        np.testing.assert_allclose(np.load(tmp_path / f"rank{rank}.npy"), expected, rtol=1e-6, atol=1e-7)
