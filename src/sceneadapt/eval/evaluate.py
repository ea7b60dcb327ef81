"""``sceneadapt evaluate``: the paper's tables from saved models, an evaluation recipe in, a report out.

    sceneadapt evaluate -c recipes/eval/demo.yaml [--out DIR] [--replications N] [--num-samples N]

Runs MDM (Stage 0), SceneAdapt over the w_s grid, extra scene rows (e.g. the single-stage SceneCo
ablation) and, for inbetweening, imputation / LoRA / CaKey (+ ablations) over the evaluation set
(:mod:`sceneadapt.eval.runner`), and writes into the output folder:

- ``results.json``: the resolved recipe, seed, package versions, machine, timings, every row's
  metrics (mean, 95% interval, per-replication values), the claims, and the per-sample files;
- ``samples/*.npz``: per-sample arrays (embeddings, per-clip collision sums, colliding-frame depths,
  MJPE, skating) from which every number can be recomputed (:mod:`sceneadapt.eval.scores`);
- ``report.md``, ``report.html`` and PNG plots (:mod:`sceneadapt.eval.report`).

It ends by printing the main table and the report's path. Bad input (a missing file, a checkpoint
of the wrong class, an adapter file of the wrong kind, a malformed recipe) is one line, exit 2,
before anything is written.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

from sceneadapt.checks import check_device
from sceneadapt.diffusion.samplers import SAMPLERS
from sceneadapt.diffusion.schedule import SPACINGS
from sceneadapt.motion.warp import KEYFRAME_WARPS
from sceneadapt.io import atomic_write, check_output_dir, staged_output
from sceneadapt.precision import add_precision_argument

FORMAT, VERSION = "sceneadapt-evaluation", 1


def evaluate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-c", "--config", required=True, help="evaluation recipe (YAML), e.g. recipes/eval/demo.yaml")
    p.add_argument("--out", help="output folder (default: the recipe's out)")
    p.add_argument("--replications", type=int, help="override protocol.replications")
    p.add_argument("--num-samples", type=int, help="override protocol.num_samples (>= 32, R-precision batches)")
    p.add_argument("--steps", type=int, help="override sampling.steps")
    p.add_argument("--sampler", choices=SAMPLERS, help="override sampling.sampler (ddim | ddpm | dpm++2m)")
    p.add_argument("--spacing", choices=SPACINGS, help="override sampling.spacing (uniform | quadratic | logsnr | karras)")
    p.add_argument("--guidance-interval", type=float, nargs=2, metavar=("SIGMA_LO", "SIGMA_HI"),
                   help="override sampling.guidance_interval: guide only where sigma is in (lo, hi]")
    p.add_argument("--keyframe-warp", choices=KEYFRAME_WARPS,
                   help="override sampling.keyframe_warp (none | root | all): warp x0 through the keyframes of every row that has them")
    add_precision_argument(p)
    p.add_argument("--device", default="cpu", help="torch device for generation (cpu, cuda)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in ("sceneadapt", "torch", "lightning", "numpy", "torchmetrics"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def _machine(device: str) -> dict[str, object]:
    import torch

    from sceneadapt.precision import cpu_model_name, fp32_gemm_gflops

    info: dict[str, object] = {"platform": platform.platform(), "processor": cpu_model_name(),
                               "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(), "device": device}
    if device.startswith("cuda") and torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    # the CPU's speed at this moment, so the report's s/sample columns can be compared across runs by ratio
    info["fp32_gemm_gflops"] = round(fp32_gemm_gflops(), 1)
    info["summary"] = (f"{info.get('gpu', info['processor'])}, {info['cpu_count']} CPUs ({info['platform']}), "
                       f"fp32 GEMM {info['fp32_gemm_gflops']:.0f} GFLOP/s")
    return info


def run(recipe_path: str | Path, *, out: str | None = None, overrides: dict | None = None, device: str = "cpu",
        log=print) -> tuple[dict, dict]:
    """Evaluate a recipe; returns ``(results, report paths)``. Importable for tests and benchmarks."""
    from sceneadapt.eval.recipe import check_files, load_recipe
    from sceneadapt.eval.runner import Evaluation

    t0 = time.perf_counter()
    recipe = load_recipe(recipe_path, overrides)
    if out:
        recipe = recipe.with_out(out)
    check_files(recipe, recipe_path)
    check_device(device)
    out_dir = Path(recipe.out)
    check_output_dir(out_dir, ["results.json", "report.md", "report.html"])
    ev = Evaluation(recipe, device=device, log=log).load()
    ev.load_data()
    with staged_output(out_dir) as stage:  # the report set appears whole or not at all
        results, paths = _run_into(ev, recipe, recipe_path, device, stage, out_dir, t0)
    return results, {k: out_dir / Path(p).relative_to(stage) for k, p in paths.items()}


def _run_into(ev, recipe, recipe_path, device: str, stage: Path, out_dir: Path, t0: float) -> tuple[dict, dict]:
    """Run the evaluation writing every file into ``stage`` (``out_dir`` is where they will live)."""
    from sceneadapt.eval.report import write_report
    from sceneadapt.eval.claims import check_claims

    tables = ev.run(stage)
    results = {
        "format": FORMAT, "version": VERSION, "recipe_path": str(recipe_path), "recipe": recipe.to_dict(),
        "seed": recipe.protocol.seed, "versions": _versions(), "machine": _machine(device),
        "protocol": {"replications": recipe.protocol.replications, "num_samples": min(recipe.protocol.num_samples, len(ev.real.entries)),
                     "max_frames": ev.max_frames, "local_grid": ev.grid_spec.to_dict(),
                     "interval": "1.96 * std / sqrt(replications), std with ddof 0 (T2M protocol)",
                     "r_precision_batch": 32, "diversity_pairs": min(recipe.protocol.diversity_pairs,
                                                                     min(recipe.protocol.num_samples, len(ev.real.entries)) - 1),
                     "fid_reference": "ground-truth test motions of the same entries (real row: training motions)"},
        "evalset": {"path": recipe.evalset.path, "entries": len(ev.real.entries), "dropped": ev.real.dropped},
        "tables": tables, "notes": ev.notes,
    }
    results["claims"] = check_claims(tables["scene_t2m"], tables["inbetween"], tables["scene_inbetween"], tables["probes"])
    if recipe.save_joints:  # the viewer plays the saved world joints of the Table 1 rows side by side
        results["viewer"] = f"sceneadapt view {out_dir}"
    results["timings"] = {**{k: round(v, 3) for k, v in ev.timings.items()}, "total_s": round(time.perf_counter() - t0, 3)}
    paths = write_report(results, stage)
    with atomic_write(stage / "results.json", "w") as f:
        json.dump(results, f, indent=1, allow_nan=False)
        f.write("\n")
    return results, paths


def evaluate_main(args: argparse.Namespace) -> int:
    from sceneadapt.eval.report import main_table

    overrides = {}
    for key, value in (("protocol.replications", args.replications), ("protocol.num_samples", args.num_samples),
                       ("sampling.steps", args.steps), ("sampling.sampler", args.sampler),
                       ("sampling.spacing", args.spacing), ("sampling.guidance_interval", args.guidance_interval),
                       ("sampling.keyframe_warp", args.keyframe_warp),
                       ("sampling.precision", args.precision)):
        if value is not None:
            overrides[key] = value
    log = (lambda s: None) if args.quiet else (lambda s: print(f"sceneadapt evaluate: {s}", file=sys.stderr))
    results, paths = run(args.config, out=args.out, overrides=overrides, device=args.device, log=log)
    print(main_table(results))
    for c in results["claims"]:
        print(f"[{c['status']}] {c['claim']}")
    print(f"report: {paths['html']} (also {paths['markdown'].name}, results.json)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    from sceneadapt.cli import main

    raise SystemExit(main(["evaluate", *sys.argv[1:]]))
