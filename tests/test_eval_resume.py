"""Resumable ``sceneadapt evaluate``: a run SIGKILLed mid-row and started again gives the same results.json as an
uninterrupted run; bad input (too many devices, nodes without a launcher, records of a changed recipe or
checkpoint, a damaged record) is one line, exit 2, and writes nothing."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from sceneadapt.commands import main

pytestmark = pytest.mark.slow

BATCHES = 4  # 32 entries per replication in batches of 8: a row has 4 shards per replication


@pytest.fixture(scope="module")
def setup(tiny_world: Path, tmp_path_factory) -> dict:
    from evaluate_fixtures import build_models, write_recipe

    root = tmp_path_factory.mktemp("resume")
    files = build_models(tiny_world, root / "models")
    recipe = write_recipe(root / "eval.yaml", tiny_world, files, root / "report", root / "evalset.json",
                          sampling={"steps": 2, "w_t": 2.5, "batch_size": 8}, scene_inbetween={"enabled": False})
    assert main(["evaluate", "-c", str(recipe), "--out", str(root / "whole"), "--quiet"]) == 0  # uninterrupted
    return {"root": root, "recipe": recipe, "files": files, "world": tiny_world}


def _records(shards: Path) -> list[str]:
    return sorted(p.stem for p in shards.glob("*.safetensors") if not p.name.startswith("."))


def _partly_done_row(keys: list[str]) -> bool:
    """Some row of Table 1 or 3 has some but not all of a replication's shards."""
    groups: dict[str, int] = {}
    for k in keys:
        if k.startswith(("scene-", "inbetween-")):
            head = k.rsplit("-b", 1)[0]
            groups[head] = groups.get(head, 0) + 1
    return any(0 < n < BATCHES for n in groups.values())


def _one_line(capsys) -> str:
    err = [line for line in capsys.readouterr().err.strip().splitlines() if line.strip()]
    assert len(err) == 1, err
    return err[0]


def test_sigkill_mid_row_then_resume_gives_the_same_results(setup):
    from test_eval_sharded import _compare

    from sceneadapt.eval.records import ShardStore

    out = setup["root"] / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "sceneadapt", "evaluate", "-c", str(setup["recipe"]), "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline, keys = time.time() + 600, []
    while time.time() < deadline and proc.poll() is None:
        keys = _records(out / "shards")
        if len(keys) >= 6 and _partly_done_row(keys):
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    keys = _records(out / "shards")
    assert _partly_done_row(keys), f"not killed mid-row: {keys}"
    assert not (out / "results.json").exists()
    store = ShardStore(out / "shards")  # no record is half-written: each one there reads back whole
    digest = store.read_manifest().digest
    for k in keys:
        store.read(k, digest)
    assert main(["evaluate", "-c", str(setup["recipe"]), "--out", str(out), "--quiet"]) == 0
    numbers, arrays = _compare(setup["root"] / "whole", out)
    assert numbers > 300 and arrays > 100
    assert not (out / "shards").exists()


def _interrupted(recipe: Path, out: Path, shards: int, monkeypatch) -> list[str]:
    """Run until ``shards`` shards are done, then stop as a KeyboardInterrupt would: records of a partial run."""
    from sceneadapt.eval.runner import Evaluation

    real, calls = Evaluation.run_item, {"n": 0}

    def stop_after(self, item):
        if calls["n"] == shards:
            raise KeyboardInterrupt
        calls["n"] += 1
        return real(self, item)

    with monkeypatch.context() as m:
        m.setattr(Evaluation, "run_item", stop_after)
        assert main(["evaluate", "-c", str(recipe), "--out", str(out), "--quiet"]) == 130
    keys = _records(out / "shards")
    assert len(keys) == shards
    return keys


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_records_of_a_changed_recipe_are_refused_by_name(setup, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    _interrupted(setup["recipe"], out, 3, monkeypatch)
    capsys.readouterr()
    before = _snapshot(out / "shards")
    assert main(["evaluate", "-c", str(setup["recipe"]), "--out", str(out), "--steps", "3", "--quiet"]) == 2
    line = _one_line(capsys)
    assert "manifest.json" in line and "sampling.steps 2 → 3" in line and "--fresh" in line, line
    assert _snapshot(out / "shards") == before and not (out / "results.json").exists()


def test_records_of_a_changed_checkpoint_are_refused_by_name(setup, tmp_path, monkeypatch, capsys):
    from evaluate_fixtures import write_recipe

    from sceneadapt.stages import Inbetweening

    files = dict(setup["files"])
    files["cakey"] = tmp_path / "cakey.safetensors"
    shutil.copy(setup["files"]["cakey"], files["cakey"])
    out = tmp_path / "out"
    recipe = write_recipe(tmp_path / "r.yaml", setup["world"], files, out, setup["root"] / "evalset.json",
                          sampling={"steps": 2, "w_t": 2.5, "batch_size": 8}, scene_inbetween={"enabled": False})
    _interrupted(recipe, out, 2, monkeypatch)
    capsys.readouterr()
    before = _snapshot(out / "shards")
    torch.manual_seed(123)  # another CaKey file of the same kind at the same path
    Inbetweening(base_ckpt=str(files["stage0"]), adapter="cakey").save_adapter_file(files["cakey"])
    assert main(["evaluate", "-c", str(recipe), "--quiet"]) == 2
    line = _one_line(capsys)
    assert "inbetween.cakey" in line and str(files["cakey"]) in line and "changed since the records were written" in line, line
    assert _snapshot(out / "shards") == before and not (out / "results.json").exists()


def test_a_damaged_record_is_named_and_nothing_is_written(setup, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    keys = _interrupted(setup["recipe"], out, 3, monkeypatch)
    capsys.readouterr()
    bad = out / "shards" / f"{keys[1]}.safetensors"
    bad.write_bytes(bad.read_bytes()[: bad.stat().st_size // 2])
    before = _snapshot(out / "shards")
    assert main(["evaluate", "-c", str(setup["recipe"]), "--out", str(out), "--quiet"]) == 2
    line = _one_line(capsys)
    assert str(bad) in line and "corrupt shard record" in line, line
    assert _snapshot(out / "shards") == before and not (out / "results.json").exists()
    flipped = bytearray(before[f"{keys[0]}.safetensors"])
    flipped[-3] ^= 0xFF  # one byte of the arrays: the header still parses, the checksum does not match
    (out / "shards" / f"{keys[0]}.safetensors").write_bytes(bytes(flipped))
    bad.unlink()
    assert main(["evaluate", "-c", str(setup["recipe"]), "--out", str(out), "--quiet"]) == 2
    line = _one_line(capsys)
    assert f"{keys[0]}.safetensors" in line and "SHA-256" in line, line


@pytest.mark.parametrize("args, option", [(["--devices", str((os.cpu_count() or 1) + 1)], "--devices"),
                                          (["--num-nodes", "2"], "--num-nodes"),
                                          (["--device", "cuda:7"], "--device"),
                                          (["--devices", "0"], "--devices")])
def test_launch_options_beyond_the_machine_are_one_line(setup, tmp_path, capsys, args, option):
    out = tmp_path / "out"
    assert main(["evaluate", "-c", str(setup["recipe"]), "--out", str(out), *args]) == 2
    line = _one_line(capsys)
    assert line.startswith(f"sceneadapt evaluate: error: {option}: "), line
    assert not out.exists()


def test_several_processes_from_python_need_a_launcher(setup, tmp_path):
    """``run()`` in a Python session cannot start the other processes (Lightning re-runs a command line)."""
    from sceneadapt.errors import InputError
    from sceneadapt.eval.evaluate import run

    if (os.cpu_count() or 1) < 2:
        pytest.skip("needs two cores")
    with pytest.raises(InputError, match="--devices: several processes need"):
        run(setup["recipe"], out=str(tmp_path / "o"), devices=2, log=lambda s: None)


@pytest.mark.ddp
def test_a_damaged_record_stops_every_rank_with_one_line(setup, tmp_path, monkeypatch):
    """Two processes: rank 0 finds the damaged record, both stop, and the command prints that one line."""
    if (os.cpu_count() or 1) < 2:
        pytest.skip("needs two cores")
    out = tmp_path / "out"
    keys = _interrupted(setup["recipe"], out, 2, monkeypatch)
    bad = out / "shards" / f"{keys[0]}.safetensors"
    bad.write_bytes(b"\x08" + bad.read_bytes()[1:40])
    res = subprocess.run([sys.executable, "-m", "sceneadapt", "evaluate", "-c", str(setup["recipe"]), "--out", str(out),
                          "--devices", "2", "--quiet"], capture_output=True, text=True, timeout=600)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert res.returncode == 2 and len(lines) == 1, res.stderr[-2000:]
    assert str(bad) in lines[0] and "corrupt shard record" in lines[0]
    assert not (out / "results.json").exists() and len(_records(out / "shards")) == 2
