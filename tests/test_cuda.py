"""CUDA paths against the CPU paths (skipped without a CUDA GPU): per-sample noise, SDF queries, local grids,
scene and motion metrics, the samplers on every stage (``benchmarks/gpu_check.py``'s checks), and a tiny
``sceneadapt evaluate --device cuda`` against the same run on the CPU."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import gpu_check  # noqa: E402

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU (none on this machine)")


@cuda
@pytest.mark.parametrize("name", list(gpu_check.CHECKS))
def test_cuda_path_equals_the_cpu_path(name, tmp_path):
    torch.backends.cuda.matmul.allow_tf32 = False
    diff, tol = gpu_check.CHECKS[name]("cuda", tmp_path)
    assert diff <= tol, f"{name}: max diff {diff:.3g} > {tol:g}"


def test_the_checks_run_on_any_machine(tmp_path):
    """The checks' code runs without a GPU (``device="cpu"`` against the CPU: no difference), so the GPU check
    script is known to run before a GPU machine is lent."""
    for name, fn in gpu_check.CHECKS.items():
        assert fn("cpu", tmp_path)[0] == 0.0, name


@cuda
@pytest.mark.slow
def test_tiny_evaluation_on_cuda_matches_the_cpu(tiny_world: Path, tmp_path):
    from evaluate_fixtures import build_models, write_recipe

    from sceneadapt.commands import main

    files = build_models(tiny_world, tmp_path / "models")
    recipe = write_recipe(tmp_path / "r.yaml", tiny_world, files, tmp_path / "cpu", tmp_path / "evalset.json",
                          sampling={"steps": 2, "w_t": 2.5, "batch_size": 16, "precision": "fp32"},
                          protocol={"replications": 1, "num_samples": 32})
    assert main(["evaluate", "-c", str(recipe), "--quiet"]) == 0
    assert main(["evaluate", "-c", str(recipe), "--quiet", "--device", "cuda", "--out", str(tmp_path / "gpu")]) == 0
    cpu, gpu = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("cpu", "gpu"))
    for a, b in zip(cpu["tables"]["scene_t2m"] + cpu["tables"]["inbetween"], gpu["tables"]["scene_t2m"] + gpu["tables"]["inbetween"]):
        assert a["name"] == b["name"]
        for key in ("cfr", "mjpe_all", "fid", "rp3"):
            if key in a["metrics"] and a["metrics"][key]["mean"] is not None:
                assert a["metrics"][key]["mean"] == pytest.approx(b["metrics"][key]["mean"], rel=0.05, abs=0.02), (a["name"], key)
