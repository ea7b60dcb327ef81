"""kill -9 in the middle of `sceneadapt fit`, then `--ckpt_path last`: the same run as one never
interrupted. Compared bitwise on CPU: weights, optimiser state and the logged losses."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from lightning.pytorch.callbacks import Callback
from test_cli_stages import RECIPE

STEPS, KILL_AT = 20, 17  # 14 batches an epoch: the kill lands mid-way through the second pass


class KillAt(Callback):
    """SIGKILLs its own process once ``step`` optimiser steps are done (a crash at a known place)."""

    def __init__(self, step: int):
        self.step = step

    def on_train_batch_end(self, trainer, *args) -> None:
        if trainer.global_step >= self.step:
            os.kill(os.getpid(), signal.SIGKILL)


def _fit(recipe: Path, root: Path, *extra: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "sceneadapt", "fit", "-c", str(recipe),
                           f"--trainer.default_root_dir={root}", f"--trainer.max_steps={STEPS}", *extra],
                          capture_output=True, text=True, timeout=300, env=env, check=False)


def _losses(root: Path) -> list[tuple[int, str]]:
    (version,) = sorted((root / "logs").glob("version_*"))  # one log version per run
    with open(version / "metrics.csv") as f:
        return [(int(r["step"]), r["train/loss"]) for r in csv.DictReader(f) if r.get("train/loss")]


@pytest.mark.slow
@pytest.mark.parametrize("bucket_pool", [0, 4], ids=["padded", "length-bucketed"])
def test_kill_9_then_resume_equals_the_uninterrupted_run(tiny_world: Path, tmp_path: Path, bucket_pool: int):
    recipe = yaml.safe_load(yaml.safe_dump(RECIPE))
    recipe["data"]["init_args"]["root"] = str(tiny_world / "humanml3d")
    recipe["data"]["init_args"]["bucket_pool"] = bucket_pool
    plain = tmp_path / "tiny.yaml"
    plain.write_text(yaml.safe_dump(recipe))
    recipe["trainer"]["callbacks"] = [{"class_path": "test_resume.KillAt", "init_args": {"step": KILL_AT}}]
    crashing = tmp_path / "crashing.yaml"
    crashing.write_text(yaml.safe_dump(recipe))

    res = _fit(plain, tmp_path / "whole")
    assert res.returncode == 0, res.stderr[-3000:]
    res = _fit(crashing, tmp_path / "killed")
    assert res.returncode == -signal.SIGKILL, res.stderr[-3000:]
    last = tmp_path / "killed" / "checkpoints" / "last.ckpt"
    saved = torch.load(last, map_location="cpu", weights_only=True)
    assert 14 < saved["global_step"] < KILL_AT  # resumes inside the second pass, replaying its start
    res = _fit(plain, tmp_path / "killed", "--ckpt_path", "last")
    assert res.returncode == 0, res.stderr[-3000:]

    whole = torch.load(tmp_path / "whole" / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)
    resumed = torch.load(last, map_location="cpu", weights_only=True)
    assert resumed["global_step"] == whole["global_step"] == STEPS
    for key, value in whole["state_dict"].items():
        assert torch.equal(value, resumed["state_dict"][key]), key  # bitwise, not merely close
    for a, b in zip(whole["optimizer_states"][0]["state"].values(), resumed["optimizer_states"][0]["state"].values()):
        assert all(torch.equal(a[k], b[k]) for k in a)
    assert _losses(tmp_path / "killed") == _losses(tmp_path / "whole")
