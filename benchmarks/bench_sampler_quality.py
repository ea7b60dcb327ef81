"""Sample quality against sampler, timestep spacing and steps: the evaluation protocol (``sceneadapt
evaluate``) rerun for each sampler × spacing × step count, one table of FID, R-P@3, CFR and keyframe
MJPE per method row, and (``--write``) the package's sampler quality table the sampling defaults read.

    .venv/bin/python benchmarks/bench_sampler_quality.py -c recipes/eval/demo.yaml \\
        [--samplers ddim dpm++2m] [--spacings uniform karras] [--steps 10 50] [--out runs/sampler_quality] \\
        [--settings ddim:uniform:50 dpm++2m:karras:10 ...] [--replications N --num-samples N] \\
        [--set KEY=VALUE ...] [--write [FILE]]
    .venv/bin/python benchmarks/bench_sampler_quality.py --from-markdown benchmarks/RESULTS.md \\
        --measured YYYY-MM-DD --write        # the table from numbers this script printed before

Every run uses the recipe's evaluation set, seeds and replications (common random numbers across
runs), with ``sampling.sampler`` / ``sampling.spacing`` / ``sampling.steps`` overridden (a spacing
other than ``uniform`` is run for step counts below the largest only: at the schedule's full count
every spacing is the same run); ``--settings`` names the runs instead of the grid. The reference is DDIM
(uniform spacing) at the largest step count given, the paper's protocol at 50; a run "matches" it when,
row by row, FID and R-P@3 lie within the reference's 95% interval and CFR and keyframe MJPE are not worse
than the reference's upper bound (mean + interval): the rule of
:func:`sceneadapt.diffusion.sampler_quality.row_matches`, which also picks the defaults. The generation
time per sample comes from the runs themselves (``generate_s``; on a shared machine it includes other
jobs' time). Each run's report is kept under ``--out/<sampler>_<steps>/`` (``<sampler>_<spacing>_<steps>``
for a non-uniform spacing), and the table, headed by the CPU's model name, is written to
``--out/quality.md`` and printed. ``--write`` also writes the rows as the package's
``sampler_quality.json`` (or FILE), with the command, date and machine that produced them.
``--from-markdown`` reads the rows back from the first table of this script's format in a markdown file
instead of running anything (rows whose sampler cell is not a plain sampler name are left out).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shlex
import sys
from pathlib import Path
from typing import Any

import torch
import yaml

from sceneadapt.diffusion.sampler_names import SAMPLERS
from sceneadapt.diffusion.sampler_quality import PACKAGED_TABLE, TABLE_FORMAT, read_quality_table
from sceneadapt.diffusion.sampler_quality import row_matches as matches  # the criterion the defaults use
from sceneadapt.eval import evaluate
from sceneadapt.io import atomic_write
from sceneadapt.precision import cpu_model_name

METHOD_ROLES = ("stage0", "sceneadapt", "scene_extra", "single_stage", "imputation", "lora", "cakey", "inbetween_extra",
                "cakey_dense")
# (metric key, column, larger is better); keyframe MJPE only exists for inbetweening rows
METRICS = (("fid", "FID", False), ("rp3", "R-P@3", True), ("cfr", "CFR", False), ("mjpe_key", "MJPE key (m)", False))
HEADER = ("| method | sampler | spacing | steps |", " | s / sample | matches ")


def grid_settings(samplers: list[str], spacings: list[str], steps: list[int]) -> list[tuple[str, str, int]]:
    """``(sampler, spacing, steps)`` of the grid: a non-uniform spacing only below the largest step count."""
    return [(sampler, spacing, n) for sampler in samplers for spacing in spacings or ["uniform"] for n in steps
            if spacing == "uniform" or n != max(steps)]


def run_grid(recipe: str | Path, samplers: list[str], steps: list[int], out: Path,
             overrides: dict[str, Any] | None = None, log=print, spacings: list[str] | None = None,
             settings: list[tuple[str, str, int]] | None = None) -> list[dict]:
    """One evaluation per (sampler, spacing, steps) of the grid (or of ``settings``); returns
    ``[{sampler, spacing, steps, results}]``."""
    runs = []
    for sampler, spacing, n in settings or grid_settings(samplers, spacings or ["uniform"], steps):
        log(f"{sampler}, {spacing} spacing, {n} steps ...")
        over = {**(overrides or {}), "sampling.sampler": sampler, "sampling.spacing": spacing, "sampling.steps": n}
        name = "_".join([sampler.replace("+", "p")] + ([spacing] if spacing != "uniform" else []) + [str(n)])
        results, _ = evaluate.run(recipe, out=str(out / name), overrides=over, log=lambda s: None)
        runs.append({"sampler": sampler, "spacing": spacing, "steps": n, "results": results})
    return runs


def _method_rows(results: dict) -> dict[str, dict]:
    tables = results["tables"]
    return {r["name"]: r for r in tables["scene_t2m"] + tables["inbetween"] if r["role"] in METHOD_ROLES}


def quality_rows(runs: list[dict]) -> list[dict]:
    """The method rows of every run, flat, as the quality table holds them: method, sampler, spacing, steps,
    ``metrics {key: {mean, ci}}`` and seconds per sample."""
    rows = []
    for run in runs:
        proto = run["results"]["protocol"]
        n = max(proto["replications"] * proto["num_samples"], 1)
        for name, row in _method_rows(run["results"]).items():
            metrics = {k: {"mean": float(s["mean"]), "ci": float(s.get("ci") or 0.0)} for k, _, _ in METRICS
                       if (s := row["metrics"].get(k)) is not None and s.get("mean") is not None}
            rows.append({"method": name, "sampler": run["sampler"], "spacing": run.get("spacing", "uniform"),
                         "steps": int(run["steps"]), "metrics": metrics, "s_per_sample": row["generate_s"] / n})
    return rows


def reference_setting(rows: list[dict]) -> tuple[str, str, int] | None:
    """DDIM, uniform, at the largest step count measured (None without a DDIM uniform row)."""
    steps = [r["steps"] for r in rows if r["sampler"] == "ddim" and r["spacing"] == "uniform"]
    return ("ddim", "uniform", max(steps)) if steps else None


def _key(r: dict) -> tuple[str, str, int]:
    return r["sampler"], r["spacing"], r["steps"]


def quality_table(rows: list[dict]) -> str:
    """Markdown: one line per (method row, setting), with the verdict against the reference."""
    ref = reference_setting(rows)
    ref_rows = {r["method"]: r for r in rows if _key(r) == ref}
    ref_name = f"DDIM {ref[2]}" if ref else "no DDIM run"
    lines = [f"{HEADER[0]} {' | '.join(c for _, c, _ in METRICS)}{HEADER[1]}{ref_name} |",
             "|---|---|---|---|" + "---|" * len(METRICS) + "---|---|"]
    for name in dict.fromkeys(r["method"] for r in rows):
        for row in (r for r in rows if r["method"] == name):
            cells = [f"{s['mean']:.3f} ± {s['ci']:.3f}" if (s := row["metrics"].get(k)) else "–" for k, _, _ in METRICS]
            verdict = "reference" if _key(row) == ref else {True: "yes", False: "no", None: "–"}[
                matches(row, ref_rows[name]) if name in ref_rows else None]
            seconds = "–" if row.get("s_per_sample") is None else f"{row['s_per_sample']:.3f}"
            lines.append(f"| {name} | {row['sampler']} | {row['spacing']} | {row['steps']} | {' | '.join(cells)} | "
                         f"{seconds} | {verdict} |")
    return "\n".join(lines)


def rows_from_markdown(text: str) -> list[dict]:
    """The rows of the first table of :func:`quality_table`'s format in ``text`` (a plain sampler name only)."""
    lines = text.splitlines()
    start = next((i for i, ln in enumerate(lines) if ln.startswith(HEADER[0]) and HEADER[1] in ln), None)
    if start is None:
        raise SystemExit("bench_sampler_quality: no quality table (a line starting "
                         f"{HEADER[0]!r}) in the markdown file")
    columns = [c.strip() for c in lines[start].strip().strip("|").split("|")]
    rows = []
    for ln in lines[start + 2:]:
        if not ln.startswith("|"):
            break
        cells = dict(zip(columns, (c.strip() for c in ln.strip().strip("|").split("|"))))
        if cells["sampler"] not in SAMPLERS:
            continue
        metrics = {}
        for key, column, _ in METRICS:
            value = cells.get(column, "–")
            if value not in ("–", "-", ""):
                mean, ci = (float(v) for v in value.split("±"))
                metrics[key] = {"mean": mean, "ci": ci}
        seconds = cells.get("s / sample", "–")
        rows.append({"method": cells["method"], "sampler": cells["sampler"], "spacing": cells["spacing"],
                     "steps": int(cells["steps"]), "metrics": metrics,
                     "s_per_sample": None if seconds in ("–", "-", "") else float(seconds)})
    return rows


def table_json(rows: list[dict], source: dict) -> dict:
    """The package's sampler quality table (:mod:`sceneadapt.diffusion.sampler_quality`) of ``rows``."""
    ref = reference_setting(rows)
    if ref is None:
        raise SystemExit("bench_sampler_quality: --write needs a DDIM uniform run (the reference)")
    return {"format": TABLE_FORMAT, "version": 1,
            "reference": dict(zip(("sampler", "spacing", "steps"), ref)),
            "rule": "a setting matches the reference when, on every method row it was measured on, FID and R-P@3 "
                    "lie inside the reference row's 95% interval and CFR and keyframe MJPE are not above its upper "
                    "bound; the default is the matching setting with the fewest steps (ties: lower mean FID)",
            "source": source, "rows": rows}


def machine_line() -> str:
    return (f"{cpu_model_name()}, {os.cpu_count()} logical CPUs, {torch.get_num_threads()} torch threads "
            f"({torch.backends.cpu.get_cpu_capability()} kernels), torch {torch.__version__}")


def _setting_arg(s: str) -> tuple[str, str, int]:
    try:
        sampler, spacing, steps = s.split(":")
        return sampler, spacing, int(steps)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SAMPLER:SPACING:STEPS, got {s!r}") from None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-c", "--config", help="evaluation recipe, e.g. recipes/eval/demo.yaml")
    ap.add_argument("--samplers", nargs="+", default=["ddim", "dpm++2m"])
    ap.add_argument("--spacings", nargs="+", default=["uniform"], help="timestep spacings (uniform | quadratic | "
                    "logsnr | karras), each below the largest step count")
    ap.add_argument("--steps", type=int, nargs="+", default=[10, 20, 50])
    ap.add_argument("--settings", type=_setting_arg, nargs="+", help="SAMPLER:SPACING:STEPS runs instead of the grid")
    ap.add_argument("--out", default="runs/sampler_quality")
    ap.add_argument("--replications", type=int)
    ap.add_argument("--num-samples", type=int)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="any recipe key for every run (value read as YAML), e.g. scene.extra=[] to leave rows out")
    ap.add_argument("--from-markdown", help="read the rows from a markdown file holding this script's table; run nothing")
    ap.add_argument("--measured", help="with --from-markdown: the date the rows were measured (YYYY-MM-DD)")
    ap.add_argument("--note", default="", help="a line on what was measured (models, protocol), kept in the table")
    ap.add_argument("--write", nargs="?", const=str(PACKAGED_TABLE), metavar="FILE",
                    help=f"write the sampler quality table (default {PACKAGED_TABLE.name} in the package)")
    args = ap.parse_args(argv)
    command = shlex.join(["benchmarks/bench_sampler_quality.py", *(sys.argv[1:] if argv is None else argv)])
    if args.from_markdown:
        if not args.measured:
            ap.error("--from-markdown needs --measured (when its rows were measured)")
        rows = rows_from_markdown(Path(args.from_markdown).read_text(encoding="utf-8"))
        source = {"command": command, "measured": args.measured, "written": datetime.date.today().isoformat(),
                  "from": args.from_markdown}
        heading = f"Sampler quality from {args.from_markdown} (measured {args.measured})"
    else:
        if not args.config:
            ap.error("give -c RECIPE (or --from-markdown FILE)")
        overrides = {k: v for k, v in (("protocol.replications", args.replications),
                                       ("protocol.num_samples", args.num_samples)) if v is not None}
        for item in args.set:
            key, sep, value = item.partition("=")
            if not sep:
                ap.error(f"--set expects KEY=VALUE, got {item!r}")
            overrides[key] = yaml.safe_load(value)
        out = Path(args.out)
        runs = run_grid(args.config, args.samplers, args.steps, out, overrides,
                        log=lambda s: print(f"bench_sampler_quality: {s}", file=sys.stderr), spacings=args.spacings,
                        settings=args.settings)
        rows = quality_rows(runs)
        proto = runs[0]["results"]["protocol"] if runs else {}
        source = {"command": command, "measured": datetime.date.today().isoformat(), "recipe": args.config,
                  "machine": machine_line(), "protocol": f"{proto.get('replications')} x {proto.get('num_samples')}"}
        heading = f"Sampler quality on {args.config} ({machine_line()})"
    if args.note:
        source["note"] = args.note
    text = f"{heading}\n\n{quality_table(rows)}\n"
    if not args.from_markdown:
        out.mkdir(parents=True, exist_ok=True)
        with atomic_write(out / "quality.md", "w") as f:
            f.write(text)
    print(text)
    if args.write:
        with atomic_write(Path(args.write), "w") as f:
            json.dump(table_json(rows, source), f, indent=1, ensure_ascii=False)
            f.write("\n")
        choice = read_quality_table(args.write).choice()  # read back: the file is one the package accepts
        print(f"wrote {args.write}: the default is {choice} (the fewest-step setting matching the reference)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
