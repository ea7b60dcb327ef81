"""What a user of ``SceneAdaptPipeline`` and ``sceneadapt generate`` expects: ``num=`` gives a list of
motions, each with its own recorded noise seed that draws it again alone (in the pipeline and in
``generate --seed k --num 1``), ``keyframes=`` takes joints or features at chosen frames, a Stage 1 model
without keyframes is an error in the API's words, and a printed motion is one short line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from tiny_stage_files import write_stage0

from sceneadapt import Motion, SceneAdaptPipeline
from sceneadapt.commands import main
from sceneadapt.errors import InputError
from sceneadapt.pipeline import pose_features


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    from sceneadapt.stages import Inbetweening

    root = tmp_path_factory.mktemp("api")
    s0 = write_stage0(root / "stage0.ckpt")
    torch.manual_seed(3)
    Inbetweening(base_ckpt=str(s0)).save_adapter_file(root / "stage1.safetensors")
    return root


def test_num_gives_motions_each_drawn_again_alone_by_its_seed(files):
    pipe = SceneAdaptPipeline.from_checkpoints(files / "stage0.ckpt")
    motions = pipe("a person jumps", seconds=1, seed=10, num=3, steps=3)
    assert isinstance(motions, list) and [m.seed for m in motions] == [10, 11, 12]
    assert np.abs(motions[0].joints - motions[1].joints).max() > 1e-3  # not one noise for all
    alone = pipe("a person jumps", seconds=1, seed=11, steps=3)
    assert isinstance(alone, Motion)
    np.testing.assert_allclose(alone.joints, motions[1].joints, atol=1e-5)  # the batch changes only GEMM shapes
    assert repr(alone) == "Motion(text='a person jumps', frames=20, seconds=1, seed=11, scene=None)"
    with pytest.raises(InputError, match="num"):
        pipe("a person jumps", num=0)


def test_generate_records_one_seed_per_sample_and_seed_k_draws_that_sample_again(files, tmp_path):
    base = ["generate", "--ckpt", str(files / "stage0.ckpt"), "--text", "a person waves", "--seconds", "1",
            "--steps", "3", "--video", "none"]
    assert main(base + ["--num", "2", "--seed", "5", "--out", str(tmp_path / "two")]) == 0
    rows = json.loads((tmp_path / "two" / "samples.json").read_text())["samples"]
    assert [r["seed"] for r in rows] == [5, 6]
    assert main(base + ["--num", "1", "--seed", "6", "--out", str(tmp_path / "one")]) == 0
    assert json.loads((tmp_path / "one" / "samples.json").read_text())["samples"][0]["seed"] == 6
    again, recorded = (np.load(tmp_path / d / f"sample0{i}_joints.npy") for d, i in (("one", 0), ("two", 1)))
    np.testing.assert_allclose(again, recorded, atol=1e-5)
    first = np.load(tmp_path / "two" / "sample00_joints.npy")
    assert np.abs(first - recorded).max() > 1e-3


def test_keyframes_as_joints_or_features_land_at_their_frames(files):
    s0 = SceneAdaptPipeline.from_checkpoints(files / "stage0.ckpt")
    clip = s0("a person walks", seconds=1, steps=3).joints  # (20, 22, 3): a pose sequence in metres
    poses = clip[[0, 9, 19]]
    stage1 = SceneAdaptPipeline.from_checkpoints(files / "stage0.ckpt", adapters=files / "stage1.safetensors")
    m = stage1("", keyframes=poses, key_frames=[0, 12, -1], seconds=1.5, keyframe_warp="all", steps=3)
    want = pose_features(stage1.model, poses)
    np.testing.assert_allclose(m.features[[0, 12, 29]], want, atol=1e-4)  # the last update is the warped x̂0
    # features of a motion go back in as they are; Stage 0 imputes them (MDM's baseline)
    imputed = s0("a person walks", keyframes=m.features[[0, -1]], key_frames=[0, -1], seconds=1.5, steps=3)
    np.testing.assert_allclose(imputed.features[[0, -1]], m.features[[0, -1]], atol=1e-4)
    with pytest.raises(InputError, match="2 frame indices for 3"):
        stage1("", keyframes=poses, key_frames=[0, 5], seconds=1.5)
    with pytest.raises(InputError, match=r"joints \(K, 22, 3\) or features \(K, 263\)"):
        stage1("", keyframes=np.zeros((2, 21, 3)), seconds=1.5)


def test_a_stage1_model_without_keyframes_is_an_error_in_the_apis_words(files, tmp_path, capsys):
    stage1 = SceneAdaptPipeline.from_checkpoints(files / "stage0.ckpt", adapters=files / "stage1.safetensors")
    with pytest.raises(InputError) as err:
        stage1("a person walks", seconds=1, steps=4)
    assert "--keyframes" not in str(err.value) and str(err.value).startswith("keyframes: a Stage 1")
    rc = main(["generate", "--ckpt", str(files / "stage0.ckpt"), "--adapters", str(files / "stage1.safetensors"),
               "--text", "a person walks", "--seconds", "1", "--video", "none", "--out", str(tmp_path / "o")])
    line = capsys.readouterr().err.strip()
    assert rc == 2 and "--keyframes" in line and len(line.splitlines()) == 1
