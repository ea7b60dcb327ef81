"""Start-pose anchoring (docs/sampling.md "Start-pose anchoring"): a rigid turn and shift about Y of the
whole motion that puts frame 0's root at the canonical start; per sample; with a keyframe warp, frame 0
held while the keyframes land; on tiny stages, every text and text + scene sample starts at the start
pose at any w_s, keyframed samples are left to their keyframes, and the evaluation records the offset."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch
from tiny_stage_files import tiny_stages

from sceneadapt.diffusion import DiffusionSchedule, KeyframeWarp, SamplingConfig, StartAnchor, sample_loop
from sceneadapt.errors import InputError
from sceneadapt.motion import joints_from_features
from sceneadapt.motion.warp import anchor_start
from sceneadapt.stages.common import Conditions
from sceneadapt.diffusion.samplers import SamplingOptions


def _abs_features(B: int = 3, T: int = 30, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Random abs-root features (float64) whose root turns and walks away from the origin, normalised
    by a non-trivial mean/std: (x_norm (B, T, 263), mean (263,), std (263,))."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(B, T, 263, generator=g, dtype=torch.float64)
    x[..., 0] = torch.cumsum(0.05 * torch.randn(B, T, generator=g, dtype=torch.float64), 1) + 0.7
    x[..., 1:3] = torch.cumsum(0.05 * torch.randn(B, T, 2, generator=g, dtype=torch.float64), 1) + torch.tensor([0.5, -1.0])
    mean, std = torch.zeros(263, dtype=torch.float64), torch.ones(263, dtype=torch.float64)
    mean[:3], std[:3] = torch.tensor([0.1, 0.2, -0.3]), torch.tensor([0.5, 2.0, 1.5])
    return (x - mean) / std, mean, std


def _pairwise(j: torch.Tensor) -> torch.Tensor:
    flat = j.flatten(1, 2)
    return torch.cdist(flat, flat, compute_mode="donot_use_mm_for_euclid_dist")


def test_anchor_is_a_rigid_move_to_the_canonical_start():
    x, mean, std = _abs_features()
    a = anchor_start(x, mean, std)
    j, ja = (joints_from_features(v * std + mean, abs_root=True) for v in (x, a))
    torch.testing.assert_close(_pairwise(ja), _pairwise(j), atol=1e-9, rtol=0)  # the same motion, moved
    start = x[:, :1].clone() * std + mean
    start[..., :3] = 0.0  # frame 0's own pose at heading 0, root at (0, 0): a real clip's canonical frame 0
    torch.testing.assert_close(ja[:, :1], joints_from_features(start, abs_root=True), atol=1e-12, rtol=0)
    assert torch.equal(a[..., 3:], x[..., 3:])  # only the root's angle and x/z channels change
    assert float(j[:, 0, 0, [0, 2]].norm(dim=-1).min()) > 0.5  # it had somewhere to move from


def test_which_leaves_the_other_samples_bit_for_bit():
    x, mean, std = _abs_features()
    a = anchor_start(x, mean, std, which=torch.tensor([True, False, True]))
    assert torch.equal(a[1], x[1])
    assert torch.equal(a[[0, 2]], anchor_start(x, mean, std)[[0, 2]])


def test_with_a_goal_keyframe_frame_zero_holds_and_the_goal_lands():
    """A goal keyframe alone would shift the whole motion (its offset held before it); with the anchor,
    frame 0 joins the keyframes at its anchored value, so the start stays while the goal lands."""
    x, mean, std = _abs_features(B=2, T=12)
    x, mean, std = x.float(), mean.float(), std.float()
    key = torch.zeros(2, 12, dtype=torch.bool)
    key[:, 9] = True
    goal = torch.randn(2, 12, 263, generator=torch.Generator().manual_seed(1))
    warp = KeyframeWarp(goal, key, "root")
    anchor = StartAnchor(mean, std, None, warp)
    anchor.check(tuple(x.shape))
    out = anchor.apply(x)
    torch.testing.assert_close(out[:, 0, :3], anchor_start(x, mean, std)[:, 0, :3])
    torch.testing.assert_close(out[:, 9, :4], goal[:, 9, :4])
    assert not torch.allclose(warp.apply(anchor_start(x, mean, std))[:, 0, :3], out[:, 0, :3])  # the goal would move it


def test_bad_statistics_or_masks_are_refused():
    with pytest.raises(InputError, match="mean and std"):
        StartAnchor(torch.zeros(5), torch.ones(5)).check((1, 4, 263))
    with pytest.raises(InputError, match="which must be bool"):
        StartAnchor(torch.zeros(263), torch.ones(263), torch.ones(2)).check((2, 4, 263))
    assert SamplingConfig().anchor_start is True


def test_the_loop_ends_at_the_anchored_x0():
    """A denoiser whose x̂0 has its root elsewhere: every loop's sample starts at the origin."""
    x, mean, std = _abs_features(B=2, T=8)
    x, mean, std = x.float(), mean.float(), std.float()

    def far_x0(x_t, t, c):
        return x

    for sampler in ("ddim", "dpm++2m", "ddpm"):
        out = sample_loop(sampler, far_x0, (2, 8, 263), DiffusionSchedule(20), steps=4, progress=False,
                          warp=StartAnchor(mean, std), generator=torch.Generator().manual_seed(0))
        root = out[:, 0, :3] * std[:3] + mean[:3]
        assert float(root.abs().max()) < 1e-4, sampler


# ---------------------------------------------------------------- on tiny stages (untrained, seconds)
@pytest.fixture(scope="module")
def stages(tmp_path_factory):
    return tiny_stages(tmp_path_factory.mktemp("anchor"))


def _first_root(model, x: torch.Tensor) -> torch.Tensor:
    """(B,) distance of the first frame's root (x, z) from the canonical start, metres."""
    return model.to_joints(x)[:, 0, 0][:, [0, 2]].norm(dim=-1)


@pytest.mark.parametrize("w_s", [0.0, 2.0])
def test_text_and_scene_samples_start_at_the_start_pose(stages, w_s):
    emb = torch.randn(2, 16, generator=torch.Generator().manual_seed(0))
    grid = (torch.rand(2, 1, 24, 24, 24, generator=torch.Generator().manual_seed(1)) < 0.3).float()
    run = dict(steps=3, seed=5, progress=False)
    s0, s2 = stages["stage0"], stages["stage2"]
    assert s0.abs_root  # the representation the anchor is for
    for sample in (lambda **k: s0.sample(Conditions(text_emb=emb), [16, 12], SamplingOptions(**run, **k)),
                   lambda **k: s2.sample(Conditions(text_emb=emb, scene=grid), [16, 12], SamplingOptions(w_t=2.5, w_s=w_s, **run, **k))):
        assert float(_first_root(s0, sample()).max()) < 1e-4
        assert float(_first_root(s0, sample(anchor_start=False)).min()) > 1e-3  # untrained: it starts elsewhere


def test_keyframed_samples_are_left_to_their_keyframes(stages):
    """Inbetweening with frame 0 a keyframe is sampled exactly as without the anchor."""
    kf = torch.randn(2, 16, 263, generator=torch.Generator().manual_seed(7))
    key = torch.zeros(2, 16, dtype=torch.bool)
    key[:, [0, 8, 15]] = True
    run = dict(steps=3, seed=5, progress=False)
    m = stages["cakey"]
    assert torch.equal(m.sample(Conditions(keyframes=kf, key_mask=key), [16, 12], SamplingOptions(**run)),
                       m.sample(Conditions(keyframes=kf, key_mask=key), [16, 12], SamplingOptions(anchor_start=False, **run)))


def test_the_evaluation_records_the_offset_and_the_options_reach_it(tmp_path):
    from sceneadapt.commands.generate import arguments as generate_arguments
    from sceneadapt.eval.per_sample import coverage_scores
    from sceneadapt.eval.recipe import load_recipe
    from sceneadapt.eval.registry import RecordContext, record_metrics
    from sceneadapt.scene import LocalGridSpec

    joints = torch.zeros(3, 5, 22, 3)
    joints[:, 0, 0, 0] = torch.tensor([0.0, 0.03, 0.3])
    joints[:, 0, 0, 2] = torch.tensor([0.0, 0.04, 0.4])
    rec = coverage_scores(joints, torch.tensor([5, 5, 5]), LocalGridSpec())
    np.testing.assert_allclose(rec["start_offset"], [0.0, 0.05, 0.5])
    rec.update(valid_frames=np.array([5]), colliding_frames=np.array([0]), colliding_depth=np.zeros(0),
               depth_sum=np.array([0.0]), joint_fraction_sum=np.array([0.0]))
    m = record_metrics(rec, RecordContext())
    assert m["start_offset"] == pytest.approx(0.55 / 3) and m["start_offset_p90"] == pytest.approx(0.41)
    path = tmp_path / "r.yaml"
    path.write_text("stage0: s.ckpt\nevaluator: e.ckpt\nout: o\nevalset: {path: es.json}\ndata: {world: w}\n")
    assert load_recipe(path).sampling.anchor_start is True
    assert load_recipe(path, {"sampling.anchor_start": False}).sampling.anchor_start is False
    p = argparse.ArgumentParser()
    generate_arguments(p)
    base = ["--out", "o", "--ckpt", "m.ckpt"]
    assert p.parse_args(base).free_start is False and p.parse_args(base + ["--free-start"]).free_start is True
