"""Keyframe motion warping (displacement map through the keyframes, docs/sampling.md): exact at the
keyframes, linear between them, held at the ends, the identity without keyframes, per sample, per
channel subset; and on tiny stages, that ``keyframe_warp: all`` lands every row's keyframes and
``none`` samples as before."""

from __future__ import annotations

import pytest
import torch
from tiny_stage_files import tiny_stages

from sceneadapt.diffusion import DiffusionSchedule, Imputation, KeyframeWarp, SamplingConfig, sample_loop
from sceneadapt.errors import InputError
from sceneadapt.motion import ROOT_CHANNELS, keyframe_warp_channels, warp_to_keyframes
from sceneadapt.stages.common import Conditions
from sceneadapt.diffusion.samplers import SamplingOptions


def _mask(B: int, T: int, frames: dict[int, list[int]]) -> torch.Tensor:
    m = torch.zeros(B, T, dtype=torch.bool)
    for b, fs in frames.items():
        m[b, fs] = True
    return m


def test_exact_at_keyframes_linear_between_and_held_at_the_ends():
    g = torch.Generator().manual_seed(0)
    x, target = torch.randn(1, 12, 5, generator=g), torch.randn(1, 12, 5, generator=g)
    key = _mask(1, 12, {0: [3, 7]})
    out = warp_to_keyframes(x, target, key)
    assert torch.equal(out[key], target[key])
    d = out - x  # the displacement added
    d3, d7 = target[0, 3] - x[0, 3], target[0, 7] - x[0, 7]
    for t in range(4, 7):
        torch.testing.assert_close(d[0, t], d3 + (t - 3) / 4 * (d7 - d3))
    for t in range(0, 3):
        torch.testing.assert_close(d[0, t], d3)  # before the first keyframe: its offset, held
    for t in range(8, 12):
        torch.testing.assert_close(d[0, t], d7)  # after the last: its offset, held


def test_identity_without_keyframes_and_each_sample_its_own_mask():
    g = torch.Generator().manual_seed(1)
    x, target = torch.randn(3, 10, 4, generator=g), torch.randn(3, 10, 4, generator=g)
    assert torch.equal(warp_to_keyframes(x, target, torch.zeros(3, 10, dtype=torch.bool)), x)
    key = _mask(3, 10, {0: [0, 9], 2: [5]})  # sample 1 has none
    out = warp_to_keyframes(x, target, key)
    assert torch.equal(out[1], x[1])
    assert torch.equal(out[key], target[key])
    torch.testing.assert_close(out[2] - x[2], (target[2, 5] - x[2, 5]).expand(10, 4))  # one keyframe: a constant shift
    for b in (0, 2):  # each sample equals the warp of that sample alone
        assert torch.equal(out[b], warp_to_keyframes(x[b : b + 1], target[b : b + 1], key[b : b + 1])[0])


def test_channel_subset_moves_only_those_channels():
    g = torch.Generator().manual_seed(2)
    x, target = torch.randn(2, 8, 263, generator=g), torch.randn(2, 8, 263, generator=g)
    key = _mask(2, 8, {0: [0, 4], 1: [7]})
    out = warp_to_keyframes(x, target, key, keyframe_warp_channels("root"))
    assert ROOT_CHANNELS == slice(0, 4)
    assert torch.equal(out[..., 4:], x[..., 4:])
    assert torch.equal(out[key][:, :4], target[key][:, :4])
    assert not torch.equal(out[..., :4], x[..., :4])
    assert keyframe_warp_channels("none") is None and keyframe_warp_channels("all") == slice(None)


def test_bad_names_and_shapes_are_refused():
    with pytest.raises(InputError, match="root"):
        keyframe_warp_channels("pose")
    with pytest.raises(ValueError, match="keyframe_warp"):
        SamplingConfig(keyframe_warp="pose")
    assert SamplingConfig().keyframe_warp == "none"
    with pytest.raises(InputError, match="key mask"):
        warp_to_keyframes(torch.zeros(1, 4, 2), torch.zeros(1, 4, 2), torch.zeros(1, 4))
    with pytest.raises(InputError, match="per frame"):  # a per-feature mask has no frame-wise offset
        KeyframeWarp(torch.zeros(1, 4, 2), torch.zeros(1, 4, 2, dtype=torch.bool)).check((1, 4, 2))


def test_the_loop_warps_x0_before_imputation():
    """x̂0 = 0 everywhere; keyframes at 0 and 5 all ones, imputation pastes 5 on channel 0 there. Warped
    first, the frames between get the keyframes' offset on every channel (then the paste); pasted
    first, channel 0's offset would be 1 − 5 between them."""
    def zero_x0(x, t, c):
        return torch.zeros_like(x)

    key = _mask(1, 6, {0: [0, 5]})
    paste = torch.zeros(1, 6, 3, dtype=torch.bool)
    paste[:, [0, 5], 0] = True
    run = dict(steps=4, progress=False, noise=torch.zeros(1, 6, 3))
    sched = DiffusionSchedule(20)
    out = sample_loop("ddim", zero_x0, (1, 6, 3), sched, warp=KeyframeWarp(torch.ones(1, 6, 3), key, "all"),
                      impute=Imputation(torch.full((1, 6, 3), 5.0), paste), **run)
    expected = torch.ones(1, 6, 3)
    expected[paste] = 5.0
    torch.testing.assert_close(out, expected)
    assert torch.equal(sample_loop("ddim", zero_x0, (1, 6, 3), sched, **run), torch.zeros(1, 6, 3))


# ---------------------------------------------------------------- on tiny stages (untrained, seconds)
@pytest.fixture(scope="module")
def stages(tmp_path_factory):
    return tiny_stages(tmp_path_factory.mktemp("warp"))


def _keys(B=2, T=16):
    kf = torch.randn(B, T, 263, generator=torch.Generator().manual_seed(7))
    key = _mask(B, T, {0: [0, 8, 15], 1: [0, 11]})
    return kf, key


def _sample(stages, row, warp, kf, key, lengths=(16, 12)):
    run = dict(steps=3, seed=5, progress=False, sampler="dpm++2m")
    if warp is not None:
        run["keyframe_warp"] = warp
    m = stages[row]
    if row in ("cakey", "lora"):
        return m.sample(Conditions(keyframes=kf, key_mask=key), list(lengths), SamplingOptions(**run))
    if row == "stage0":  # MDM's imputation baseline
        return m.sample(Conditions(text_emb=torch.zeros(2, 16), keyframes=kf, key_mask=key), list(lengths), SamplingOptions(**run))
    return m.sample(Conditions(text_emb=torch.zeros(2, 16), keyframes=kf, key_mask=key), list(lengths), SamplingOptions(w_t=1.0, w_s=0.0, **run))


@pytest.mark.parametrize("row", ["cakey", "lora", "stage0", "stage2"])
def test_every_row_lands_its_keyframes_with_all_and_none_is_unchanged(stages, row):
    kf, key = _keys()
    none = _sample(stages, row, "none", kf, key)
    assert torch.equal(none, _sample(stages, row, None, kf, key))  # none = the default = the paper's sampling
    warped = _sample(stages, row, "all", kf, key)
    assert torch.equal(warped[key], kf[key])  # the solver's last update is the warped x̂0 itself
    assert not torch.allclose(warped[~key], none[~key])  # the frames between move too
    if row in ("cakey", "stage2"):  # nothing pastes keyframes there: without the warp they miss
        assert float((none[key] - kf[key]).abs().mean()) > 0.1
    root = _sample(stages, row, "root", kf, key)
    assert torch.equal(root[key][:, :4], kf[key][:, :4])


def test_all_zero_key_mask_and_text_only_sampling_are_bit_identical(stages):
    """Text-only sampling (no keyframes, or Stage 2's all-zero keyframe mask) is untouched by the warp."""
    kf, _ = _keys()
    empty = torch.zeros(2, 16, dtype=torch.bool)
    for row in ("cakey", "stage2"):
        assert torch.equal(_sample(stages, row, "all", kf, empty), _sample(stages, row, "none", kf, empty))
    emb = torch.randn(2, 16, generator=torch.Generator().manual_seed(0))
    run = dict(steps=3, seed=5, progress=False)
    s0, s2 = stages["stage0"], stages["stage2"]
    assert torch.equal(s2.sample(Conditions(text_emb=emb), [16, 12], SamplingOptions(keyframe_warp="all", **run)),
                       s2.sample(Conditions(text_emb=emb), [16, 12], SamplingOptions(**run)))
    assert torch.equal(s0.sample(Conditions(text_emb=emb), [16, 12], SamplingOptions(keyframe_warp="all", **run)),
                       s0.sample(Conditions(text_emb=emb), [16, 12], SamplingOptions(**run)))


def test_recipe_and_cli_options_reach_the_sampling_settings(tmp_path):
    import argparse

    from sceneadapt.commands.evaluate import arguments as evaluate_arguments
    from sceneadapt.commands.generate import arguments as generate_arguments
    from sceneadapt.eval.recipe import load_recipe

    path = tmp_path / "r.yaml"
    path.write_text("stage0: s.ckpt\nevaluator: e.ckpt\nout: o\nevalset: {path: es.json}\ndata: {world: w}\n")
    assert load_recipe(path).sampling.keyframe_warp == "none"
    assert load_recipe(path, {"sampling.keyframe_warp": "root"}).sampling.keyframe_warp == "root"
    with pytest.raises(InputError, match=r"sampling.keyframe_warp must be one of none \| root \| all") as e:
        load_recipe(path, {"sampling.keyframe_warp": "pose"})
    assert str(path) in str(e.value)
    for add, extra in ((evaluate_arguments, ["-c", "r.yaml"]), (generate_arguments, ["--out", "o", "--ckpt", "m.ckpt"])):
        p = argparse.ArgumentParser()
        add(p)
        assert p.parse_args(extra).keyframe_warp in (None, "none")
        assert p.parse_args(extra + ["--keyframe-warp", "all"]).keyframe_warp == "all"
