"""Sharded ``sceneadapt evaluate``: the cut into shards and their seeds do not depend on the world size, and a
two-process CPU run (gloo, Lightning Fabric) writes the same ``results.json`` and sample arrays as one process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from sceneadapt.eval import shard as S
from sceneadapt.stages.common import Conditions
from sceneadapt.diffusion.samplers import SamplingOptions


def test_entry_seeds_are_the_entrys_own():
    """An entry's seed depends on (seed, replication, entry, stream) alone: not on its batch mates or their order."""
    a = S.entry_seeds(0, 2, [7, 3, 11])
    assert a == [S.entry_seeds(0, 2, [e])[0] for e in (7, 3, 11)]
    assert S.entry_seeds(0, 2, [11, 7]) == [a[2], a[0]]
    assert len({*a, *S.entry_seeds(0, 3, [7, 3, 11]), *S.entry_seeds(1, 2, [7, 3, 11]),
                *S.entry_seeds(0, 2, [7, 3, 11], S.TABLE4)}) == 12


def test_assign_covers_every_shard_once_and_balances():
    rng = np.random.default_rng(0)
    items = [S.WorkItem("scene", r % 3, r // 3, b, f"row{r % 3}", float(c))
             for r in range(9) for b, c in enumerate(rng.integers(1, 50, 4))]
    total = sum(i.cost for i in items)
    for world in (1, 2, 3, 5):
        ranks = S.assign(items, world)
        keys = [i.key for rank in ranks for i in rank]
        assert sorted(keys) == sorted(i.key for i in items) and len(set(keys)) == len(items)
        for rank in ranks:  # each rank runs its shards in the order one process would
            pos = [items.index(i) for i in rank]
            assert pos == sorted(pos)
        assert S.makespan(items, world) <= total / world + max(i.cost for i in items)  # LPT's bound
        assert S.assign(items, world) == ranks  # deterministic


def test_length_batches_do_not_depend_on_the_world():
    lengths = np.array([40, 90, 90, 60, 120, 30])
    batches = S.length_batches(np.array([0, 2, 3, 4, 5, 1]), lengths, 4)
    assert [b.tolist() for b in batches] == [[4, 2, 1, 3], [0, 5]]  # longest first, ties in the ids' order


def test_a_samples_noise_is_its_own_whatever_shares_its_batch(tmp_path):
    """Per-sample seeds: a sample drawn alone equals the same sample drawn among others (same seed), to float
    tolerance (the batch changes the GEMM shapes), and a batch's order does not change any sample's noise."""
    from tiny_stage_files import write_stage0

    from sceneadapt.stages import TextToMotion, load_stage

    model = load_stage(write_stage0(tmp_path / "s0.ckpt"), TextToMotion).eval()
    text = model.encode_text(["walk", "jump", "wave"])
    lengths = torch.tensor([30, 30, 30])
    kw = dict(w_t=2.5, steps=4, sampler="ddpm", progress=False)  # ddpm: noise at every step, not only x_T
    together = model.sample(Conditions(text_emb=text), lengths, SamplingOptions(seed=[11, 12, 13], **kw))
    alone = model.sample(Conditions(text_emb=text[1:2]), lengths[1:2], SamplingOptions(seed=[12], **kw))
    flipped = model.sample(Conditions(text_emb=text.flip(0)), lengths, SamplingOptions(seed=[13, 12, 11], **kw))
    torch.testing.assert_close(alone[0], together[1], rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(flipped.flip(0), together, rtol=1e-4, atol=1e-4)
    other = model.sample(Conditions(text_emb=text[1:2]), lengths[1:2], SamplingOptions(seed=[99], **kw))
    assert (other[0] - together[1]).abs().max() > 1e-2  # the seed matters


def _compare(a: Path, b: Path) -> tuple[int, int]:
    """Every number of two results.json (timings, machine and run facts aside) and every array of their
    sample files (the ``seconds`` timings aside) must be bitwise equal; returns (numbers, arrays) compared."""
    ra, rb = (json.loads((p / "results.json").read_text()) for p in (a, b))
    skip, timing = {"timings", "machine", "run", "versions", "viewer", "precision"}, {"seconds_per_sample", "generate_s"}
    count = [0]

    def walk(x, y, where):
        if isinstance(x, dict):
            assert set(x) - timing == set(y) - timing, where
            for k in set(x) - timing:
                walk(x[k], y[k], f"{where}.{k}")
        elif isinstance(x, list):
            assert len(x) == len(y), where
            for i, (u, v) in enumerate(zip(x, y)):
                walk(u, v, f"{where}[{i}]")
        else:
            count[0] += isinstance(x, float)
            assert x == y or where.endswith(".out"), f"{where}: {x!r} != {y!r}"

    for key in set(ra) - skip:
        walk(ra[key], rb[key], key)
    # what the rows were sampled in is the same; the threads each process ran are a machine fact
    assert {k: v for k, v in ra["precision"]["sampled"].items() if k != "threads"} == \
        {k: v for k, v in rb["precision"]["sampled"].items() if k != "threads"}
    names = sorted(p.name for p in (a / "samples").glob("*.npz"))
    assert names and names == sorted(p.name for p in (b / "samples").glob("*.npz"))
    arrays = 0
    for name in names:
        with np.load(a / "samples" / name, allow_pickle=False) as za, np.load(b / "samples" / name, allow_pickle=False) as zb:
            assert sorted(za.files) == sorted(zb.files), name
            for k in za.files:
                if k != "seconds":
                    assert np.array_equal(za[k], zb[k]), f"{name}: {k}"
                    arrays += 1
    return count[0], arrays


@pytest.fixture(scope="module")
def tiny_eval(tiny_world: Path, tmp_path_factory) -> dict:
    from evaluate_fixtures import build_models, write_recipe

    root = tmp_path_factory.mktemp("sharded")
    files = build_models(tiny_world, root / "models")
    recipe = write_recipe(root / "eval.yaml", tiny_world, files, root / "report", root / "evalset.json",
                          probes={"enabled": True, "num": 4, "seconds": 2.0}, sampling={"steps": 2, "w_t": 2.5, "batch_size": 12})
    return {"root": root, "recipe": recipe, "files": files, "world": tiny_world}


@pytest.mark.slow
@pytest.mark.ddp
@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="two CPU processes need two cores (--devices refuses more)")
def test_two_gloo_processes_write_what_one_process_writes(tiny_eval):
    """``--devices 2`` on the CPU (two processes, gloo) gives the same results.json, bitwise, and
    the same sample files as one process; both ranks ran shards, and the shard records are gone afterwards."""
    root = tiny_eval["root"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    runs = {}
    for devices in (1, 2):
        out = root / f"out{devices}"
        res = subprocess.run([sys.executable, "-m", "sceneadapt", "evaluate", "-c", str(tiny_eval["recipe"]), "--out", str(out),
                              "--devices", str(devices)], capture_output=True, text=True, env=env, timeout=900)
        assert res.returncode == 0, res.stderr[-3000:]
        runs[devices] = (out, res.stderr)
    numbers, arrays = _compare(runs[1][0], runs[2][0])
    assert numbers > 500 and arrays > 200
    assert "[rank 1/2]" in runs[2][1] and "done in" in runs[2][1]  # rank 1 ran shards of its own
    two = json.loads((runs[2][0] / "results.json").read_text())
    assert two["run"]["world_size"] == 2 and two["run"]["shards"] > 40
    assert not (runs[2][0] / "shards").exists()
