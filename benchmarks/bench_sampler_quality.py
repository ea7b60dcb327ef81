"""Sample quality against sampler, timestep spacing and steps: the evaluation protocol (``sceneadapt
evaluate``) rerun for each sampler × spacing × step count, one table of FID, R-P@3, CFR and keyframe
MJPE per method row.

    .venv/bin/python benchmarks/bench_sampler_quality.py -c recipes/eval/demo.yaml \\
        [--samplers ddim dpm++2m] [--spacings uniform quadratic] [--steps 10 20 50] [--out runs/sampler_quality] \\
        [--replications N --num-samples N]

Every run uses the recipe's evaluation set, seeds and replications (common random numbers across
runs), with ``sampling.sampler`` / ``sampling.spacing`` / ``sampling.steps`` overridden (a spacing
other than ``uniform`` is run for step counts below the schedule's only: at all of them every spacing
is the full schedule). The reference is the recipe's paper protocol, DDIM (uniform spacing) at the
largest step count given; a run "matches" it when, row by row, FID and R-P@3
lie within the reference's 95% interval and CFR and keyframe MJPE are not worse than the
reference's upper bound (mean + interval). The generation time per sample comes from the runs
themselves (``generate_s``; on a shared machine it includes other jobs' time). Each run's report is
kept under ``--out/<sampler>_<steps>/`` (``<sampler>_<spacing>_<steps>`` for a non-uniform spacing),
and the table, headed by the CPU's model name, is written to ``--out/quality.md``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

import torch

from sceneadapt.eval import evaluate
from sceneadapt.io import atomic_write
from sceneadapt.precision import cpu_model_name

METHOD_ROLES = ("stage0", "sceneadapt", "scene_extra", "single_stage", "imputation", "lora", "cakey", "inbetween_extra",
                "cakey_dense")
# (metric key, column, larger is better); keyframe MJPE only exists for inbetweening rows
METRICS = (("fid", "FID", False), ("rp3", "R-P@3", True), ("cfr", "CFR", False), ("mjpe_key", "MJPE key (m)", False))
MATCH_WITHIN = ("fid", "rp3")  # within the reference's interval
MATCH_NOT_WORSE = ("cfr", "mjpe_key")  # not above the reference's upper bound


def run_grid(recipe: str | Path, samplers: list[str], steps: list[int], out: Path,
             overrides: dict[str, Any] | None = None, log=print, spacings: list[str] | None = None) -> list[dict]:
    """One evaluation per (sampler, spacing, steps), a non-uniform spacing only below the largest step
    count; returns ``[{sampler, spacing, steps, results}]``."""
    runs = []
    for sampler in samplers:
        for spacing in spacings or ["uniform"]:
            for n in steps:
                if spacing != "uniform" and n == max(steps):
                    continue
                log(f"{sampler}, {spacing} spacing, {n} steps ...")
                over = {**(overrides or {}), "sampling.sampler": sampler, "sampling.spacing": spacing, "sampling.steps": n}
                name = "_".join([sampler.replace("+", "p")] + ([spacing] if spacing != "uniform" else []) + [str(n)])
                results, _ = evaluate.run(recipe, out=str(out / name), overrides=over, log=lambda s: None)
                runs.append({"sampler": sampler, "spacing": spacing, "steps": n, "results": results})
    return runs


def _method_rows(results: dict) -> dict[str, dict]:
    tables = results["tables"]
    return {r["name"]: r for r in tables["scene_t2m"] + tables["inbetween"] if r["role"] in METHOD_ROLES}


def _stat(row: dict, key: str) -> tuple[float, float] | None:
    s = row["metrics"].get(key)
    if s is None or s.get("mean") is None:
        return None
    return float(s["mean"]), float(s.get("ci") or 0.0)


def matches(row: dict, ref: dict) -> bool | None:
    """The module docstring's criterion for one method row against the same row of the reference run."""
    verdict = None
    for key in MATCH_WITHIN + MATCH_NOT_WORSE:
        a, b = _stat(row, key), _stat(ref, key)
        if a is None or b is None:
            continue
        ok = abs(a[0] - b[0]) <= b[1] if key in MATCH_WITHIN else a[0] <= b[0] + b[1]
        verdict = ok if verdict is None else verdict and ok
    return verdict


def quality_table(runs: list[dict]) -> str:
    """Markdown: one line per (method row, sampler, steps), with the verdict against the reference."""
    ref_run = max((r for r in runs if r["sampler"] == "ddim" and r.get("spacing", "uniform") == "uniform"),
                  key=lambda r: r["steps"], default=None)
    ref_rows = _method_rows(ref_run["results"]) if ref_run else {}
    ref_name = f"DDIM {ref_run['steps']}" if ref_run else "no DDIM run"
    lines = [f"| method | sampler | spacing | steps | {' | '.join(c for _, c, _ in METRICS)} | s / sample | "
             f"matches {ref_name} |", "|---|---|---|---|" + "---|" * len(METRICS) + "---|---|"]
    names = list(_method_rows(runs[0]["results"])) if runs else []
    for name in names:
        for run in runs:
            row = _method_rows(run["results"]).get(name)
            if row is None:
                continue
            cells = []
            for key, _, _ in METRICS:
                s = _stat(row, key)
                cells.append("–" if s is None else f"{s[0]:.3f} ± {s[1]:.3f}")
            proto = run["results"]["protocol"]
            n = proto["replications"] * proto["num_samples"]
            verdict = "reference" if run is ref_run else {True: "yes", False: "no", None: "–"}[
                matches(row, ref_rows[name]) if name in ref_rows else None]
            lines.append(f"| {name} | {run['sampler']} | {run.get('spacing', 'uniform')} | {run['steps']} | {' | '.join(cells)} | "
                         f"{row['generate_s'] / max(n, 1):.3f} | {verdict} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-c", "--config", required=True, help="evaluation recipe, e.g. recipes/eval/demo.yaml")
    ap.add_argument("--samplers", nargs="+", default=["ddim", "dpm++2m"])
    ap.add_argument("--spacings", nargs="+", default=["uniform"], help="timestep spacings (uniform | quadratic | "
                    "logsnr | karras), each below the largest step count")
    ap.add_argument("--steps", type=int, nargs="+", default=[10, 20, 50])
    ap.add_argument("--out", default="runs/sampler_quality")
    ap.add_argument("--replications", type=int)
    ap.add_argument("--num-samples", type=int)
    args = ap.parse_args(argv)
    overrides = {k: v for k, v in (("protocol.replications", args.replications),
                                   ("protocol.num_samples", args.num_samples)) if v is not None}
    out = Path(args.out)
    runs = run_grid(args.config, args.samplers, args.steps, out, overrides,
                    log=lambda s: print(f"bench_sampler_quality: {s}", file=sys.stderr), spacings=args.spacings)
    table = quality_table(runs)
    machine = (f"{cpu_model_name()}, {os.cpu_count()} logical CPUs, {torch.get_num_threads()} torch threads "
               f"({torch.backends.cpu.get_cpu_capability()} kernels), torch {torch.__version__}")
    text = f"Sampler quality on {args.config} ({machine})\n\n{table}\n"
    out.mkdir(parents=True, exist_ok=True)
    with atomic_write(out / "quality.md", "w") as f:
        f.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
