"""Noise optimisation from the Python API and ``sceneadapt generate --optimise-noise`` on a Stage 0 model in a
room: iteration 0 is the plain deterministic sample, the per-iteration log is written beside the samples,
and a bad option is one line naming it, exit 2, nothing written."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from tiny_stage_files import write_room, write_stage0, write_stage2

from sceneadapt import SceneAdaptPipeline
from sceneadapt.commands import main
from sceneadapt.diffusion.noise_opt import NoiseOptConfig
from sceneadapt.errors import InputError


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("dno")
    write_stage2(write_stage0(root / "stage0.ckpt"), root / "stage2.safetensors")
    write_room(root / "room.glb")
    return root


def test_pipeline_optimises_noise_on_stage0_in_a_room(files):
    pipe = SceneAdaptPipeline.from_checkpoints(files / "stage0.ckpt")
    config = NoiseOptConfig(iterations=6, warm_up=1, ddim_steps=3)
    room = dict(scene=files / "room.glb", start=(1.0, 1.0, 0.0), seconds=1.0, seed=2, num=2)
    # one iteration inside the warm-up (learning rate 0 at step 0): the noise stays where the seed put it
    still = NoiseOptConfig(iterations=1, ddim_steps=3)
    motions = pipe("a person walks", optimise_noise=config, **room)
    first = pipe("a person walks", optimise_noise=still, **room)
    assert [len(m.noise_opt_log) for m in motions] == [7, 7] and motions[0].noise_opt_log[0]["iteration"] == 0
    assert motions[0].noise_opt_log[0]["scene"] == first[0].noise_opt_log[0]["scene"]
    assert first[0].noise_opt_log[-1]["scene"] == pytest.approx(first[0].noise_opt_log[0]["scene"], rel=1e-5)
    assert not np.array_equal(motions[0].joints, first[0].joints)  # the optimised sample moved
    with pytest.raises(InputError, match="nothing to optimise"):
        pipe("a person walks", seconds=1.0, optimise_noise=config)


def test_a_scene_aware_model_optimises_with_its_grid_too(files):
    pipe = SceneAdaptPipeline.from_checkpoints(files / "stage0.ckpt", adapters=files / "stage2.safetensors")
    (m,) = pipe("a person walks", scene=files / "room.glb", start=(1.0, 1.0, 0.0), seconds=1.0, num=1, w_s=0.5,
                optimise_noise=NoiseOptConfig(iterations=3, warm_up=0, ddim_steps=2))
    assert [e["iteration"] for e in m.noise_opt_log] == [0, 1, 2, "final"] and np.isfinite(m.joints).all()
    assert m.noise_opt_log[-1]["scene"] != m.noise_opt_log[0]["scene"]


def test_generate_writes_the_log_beside_the_samples(files, tmp_path):
    out = tmp_path / "o"
    rc = main(["generate", "--ckpt", str(files / "stage0.ckpt"), "--text", "a person walks", "--scene", str(files / "room.glb"),
               "--start", "1,1,0", "--seconds", "1", "--num", "2", "--video", "none", "--out", str(out), "--optimise-noise",
               "--noise-opt-iterations", "3", "--noise-opt-steps", "2", "--noise-opt-warm-up", "0"])
    assert rc == 0
    log = json.loads((out / "noise_opt_log.json").read_text())
    assert log["config"]["iterations"] == 3 and log["config"]["ddim_steps"] == 2
    (caption,) = log["captions"]
    assert caption["seeds"] == [0, 1] and [e["iteration"] for e in caption["iterations"]] == [0, 1, 2, "final"]
    assert all(len(e["scene"]) == 2 and len(e["loss"]) == 2 for e in caption["iterations"])
    assert (out / "sample01_joints.npy").is_file()


@pytest.mark.parametrize("flags, option", [
    (["--noise-opt-iterations", "0"], "--noise-opt-iterations"), (["--noise-opt-iterations", "-2"], "--noise-opt-iterations"),
    (["--noise-opt-lr", "0"], "--noise-opt-lr"), (["--noise-opt-lr", "-0.1"], "--noise-opt-lr"),
    (["--noise-opt-margin", "-0.05"], "--noise-opt-margin"), (["--noise-opt-goal", "1,x"], "--noise-opt-goal"),
])
def test_bad_noise_opt_option_is_one_line_exit_2_nothing_written(files, tmp_path, capsys, flags, option):
    out = tmp_path / "o"
    rc = main(["generate", "--ckpt", str(files / "stage0.ckpt"), "--text", "a person walks", "--scene", str(files / "room.glb"),
               "--seconds", "1", "--video", "none", "--out", str(out), "--optimise-noise", *flags])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and f"{option}:" in err
    assert not out.exists()


def test_noise_opt_options_need_the_switch(files, tmp_path, capsys):
    rc = main(["generate", "--ckpt", str(files / "stage0.ckpt"), "--text", "a person walks", "--seconds", "1",
               "--video", "none", "--out", str(tmp_path / "o"), "--noise-opt-iterations", "5"])
    assert rc == 2 and "--noise-opt-iterations: needs --optimise-noise" in capsys.readouterr().err
