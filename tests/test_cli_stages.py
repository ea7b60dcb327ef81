"""`sceneadapt fit` / `generate` as a user runs them: recipes, checkpoints, resume after a kill,
2-process DDP on CPU, and the CLI's one-line errors (exit 2)."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from sceneadapt.commands import main

RECIPE = {
    "seed_everything": 1,
    "model": {
        "class_path": "sceneadapt.stages.TextToMotion",
        "init_args": {"text_encoder": "${data.init_args.text_encoder}",
                      "backbone": {"latent_dim": 32, "num_layers": 2, "num_heads": 2, "ff_size": 64},
                      "diffusion": {"steps": 20}, "sampling": {"steps": 3}},
    },
    "data": {
        "class_path": "sceneadapt.datamodules.HumanML3DDataModule",
        "init_args": {"root": None, "batch_size": 2, "text_encoder": "hash:16", "max_motion_length": 64},
    },
    "trainer": {"max_steps": 4, "val_check_interval": 2, "check_val_every_n_epoch": None, "limit_val_batches": 1,
                "log_every_n_steps": 1, "enable_progress_bar": False, "enable_model_summary": False,
                "accelerator": "cpu", "devices": 1},
}


def _sceneadapt(*args: str, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "sceneadapt", *args], capture_output=True, text=True,
                          timeout=timeout, env=env, **kw)


@pytest.fixture(scope="module")
def recipe(tiny_world: Path, tmp_path_factory) -> Path:
    r = yaml.safe_load(yaml.safe_dump(RECIPE))
    r["data"]["init_args"]["root"] = str(tiny_world / "humanml3d")
    path = tmp_path_factory.mktemp("recipe") / "tiny.yaml"
    path.write_text(yaml.safe_dump(r))
    return path


def _step(ckpt: Path) -> int:
    return int(torch.load(ckpt, map_location="cpu", weights_only=True)["global_step"])


@pytest.mark.slow
def test_fit_then_generate(recipe: Path, tmp_path: Path):
    root = tmp_path / "run"
    res = _sceneadapt("fit", "-c", str(recipe), f"--trainer.default_root_dir={root}")
    assert res.returncode == 0, res.stderr[-3000:]
    last = root / "checkpoints" / "last.ckpt"
    assert last.is_file() and _step(last) == 4
    assert (root / "logs" / "version_0" / "metrics.csv").is_file()
    # a rerun never aborts on the saved config
    res = _sceneadapt("fit", "-c", str(recipe), f"--trainer.default_root_dir={root}", "--trainer.max_steps=6",
                      "--ckpt_path", "last")
    assert res.returncode == 0, res.stderr[-3000:]
    assert _step(last) == 6

    # `sceneadapt test` runs the validation loss on the test split from a checkpoint
    assert main(["test", "-c", str(recipe), f"--trainer.default_root_dir={root}", "--ckpt_path", str(last)]) == 0

    out = tmp_path / "gen"
    rc = main(["generate", "--ckpt", str(last), "--text", "a person walks forward", "--seconds", "2", "--num", "2",
               "--steps", "3", "--video", "gif", "--out", str(out)])
    assert rc == 0
    for i in range(2):
        j = out / f"sample{i:02d}_joints.npy"
        assert j.is_file() and (out / f"sample{i:02d}_features.npy").is_file() and (out / f"sample{i:02d}.gif").is_file()
    import numpy as np

    assert np.load(out / "sample00_joints.npy").shape == (40, 22, 3)
    # keyframes on a Stage 0 model: MDM's imputation baseline keeps them exactly
    from sceneadapt.motion import canonical_joints

    key_src = Path(yaml.safe_load(recipe.read_text())["data"]["init_args"]["root"]) / "new_joints"
    key_file = sorted(key_src.glob("*.npy"))[0]
    rc = main(["generate", "--ckpt", str(last), "--text", "a person walks", "--keyframes", str(key_file), "--key-frames",
               "0,-1", "--seconds", "2", "--steps", "3", "--video", "none", "--out", str(tmp_path / "imp")])
    assert rc == 0
    got = np.load(tmp_path / "imp" / "sample00_joints.npy")
    want = canonical_joints(np.load(key_file))
    np.testing.assert_allclose(got[0], want[0], atol=2e-3)
    assert main(["generate", "--ckpt", str(last), "--text", "walk", "--seconds", "60", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_kill_and_resume_continues_from_the_saved_step(recipe: Path, tmp_path: Path):
    root = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "sceneadapt", "fit", "-c", str(recipe),
                             f"--trainer.default_root_dir={root}", "--trainer.max_steps=100000"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, start_new_session=True)
    last = root / "checkpoints" / "last.ckpt"
    deadline = time.time() + 240
    while time.time() < deadline and not (last.is_file() and _step(last) >= 4):
        time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert last.is_file(), "no checkpoint was written before the kill"
    saved = _step(last)
    res = _sceneadapt("fit", "-c", str(recipe), f"--trainer.default_root_dir={root}",
                      f"--trainer.max_steps={saved + 2}", "--ckpt_path", "last")
    assert res.returncode == 0, res.stderr[-3000:]
    assert _step(last) == saved + 2
    (version,) = (root / "logs").glob("version_*")  # the resumed run continues the killed run's log
    with open(version / "metrics.csv") as f:
        steps = [int(r["step"]) for r in csv.DictReader(f) if r.get("train/loss")]
    assert steps == sorted(set(steps)) and steps[-1] == saved + 1  # no step logged twice


@pytest.mark.slow
@pytest.mark.ddp
def test_fit_ddp_two_cpu_processes(recipe: Path, tmp_path: Path):
    root = tmp_path / "ddp"
    res = _sceneadapt("fit", "-c", str(recipe), f"--trainer.default_root_dir={root}", "--trainer.strategy=ddp",
                      "--trainer.devices=2", "--trainer.max_steps=2", timeout=400)
    assert res.returncode == 0, res.stderr[-3000:]
    assert _step(root / "checkpoints" / "last.ckpt") == 2


def test_recipe_errors_are_one_line(recipe: Path, capsys):
    assert main(["fit", "-c", str(recipe), "--model.init_args.latnt_dim=3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "latnt_dim" in err[0]
    assert main(["fit", "-c", str(recipe), "--model.init_args.backbone.latent_dim=abc"]) == 2
    assert "latent_dim" in capsys.readouterr().err
    assert main(["fit", "-c", str(recipe), "--data.init_args.root=/nonexistent/hml"]) == 2
    assert "/nonexistent/hml" in capsys.readouterr().err


def test_generate_bad_inputs(tmp_path: Path, capsys):
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"\x00" * 64)
    out = tmp_path / "out"
    for args, fault in (
        (["--ckpt", str(junk), "--text", "walk"], "junk.ckpt"),
        (["--ckpt", str(junk), "--text", "   "], "empty caption"),
        (["--ckpt", str(junk), "--text", "walk", "--wt", "-1"], "--wt"),
        (["--ckpt", str(junk), "--text", "walk", "--start", "1,2"], "--start"),
    ):
        assert main(["generate", *args, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and fault in err[0], err
    assert not out.exists()
