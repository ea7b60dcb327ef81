"""``sceneadapt evaluate``: the paper's tables from saved models, an evaluation recipe in, a report out.

    sceneadapt evaluate -c recipes/eval/demo.yaml [--out DIR] [--replications N] [--num-samples N]
    sceneadapt evaluate -c recipes/eval/demo.yaml --devices 2          # two processes (gloo on CPU)
    sceneadapt evaluate -c recipes/eval/paper.yaml --plan              # samples per row, estimated time

Runs MDM (Stage 0), SceneAdapt over the w_s grid, extra scene rows (e.g. the single-stage SceneCo
ablation) and, for inbetweening, imputation / LoRA / CaKey (+ ablations) over the evaluation set
(:mod:`sceneadapt.eval.runner`), and writes into the output folder:

- ``results.json``: the resolved recipe, seed, package versions, machine, the precision it sampled in
  and the one each model file records it was trained in, timings, every row's metrics (mean, 95%
  interval, per-replication values), the claims, and the per-sample files;
- ``samples/*.npz``: per-sample arrays (embeddings, per-clip collision sums, colliding-frame depths,
  MJPE, skating) from which every number can be recomputed (:mod:`sceneadapt.eval.scores`);
- ``report.md``, ``report.html`` and PNG plots (:mod:`sceneadapt.eval.report`).

It ends by printing the main table and the report's path. Bad input (a missing file, a checkpoint
of the wrong class, an adapter file of the wrong kind, a malformed recipe, more ``--devices`` than the
machine has, ``--num-nodes`` without a launcher, records of another evaluation, a damaged record) is one
line, exit 2, before anything is written.

Scale (docs/scale.md): the work is cut into shards, one batch of one row in one replication
(:mod:`sceneadapt.eval.shard`), that ``--devices`` processes (or GPUs) on ``--num-nodes`` nodes share
through Lightning Fabric (:mod:`sceneadapt.eval.launch`); each shard's record is written under
``<out>/shards/`` as it finishes (:mod:`sceneadapt.eval.records`), so a killed run started again resumes
where it stopped, and rank 0 joins the records into the report (:mod:`sceneadapt.eval.assemble`): the same
``results.json`` for any number of processes. ``--plan`` prints what a recipe costs before it runs
(:mod:`sceneadapt.eval.plan`).
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

from sceneadapt.errors import InputError
from sceneadapt.eval.shard import assign
from sceneadapt.io import atomic_write, check_output_dir, staged_output

FORMAT, VERSION = "sceneadapt-evaluation", 1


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
        devices: int = 1, num_nodes: int = 1, strategy: str = "auto", fresh: bool = False, relaunchable: bool = False,
        log=print) -> tuple[dict | None, dict]:
    """Evaluate a recipe; returns ``(results, report paths)`` on rank 0 (``(None, {})`` on the others).

    Importable for tests and benchmarks. Several processes (``devices`` × ``num_nodes`` > 1) need a launcher
    (torchrun, srun) or ``relaunchable`` (the ``sceneadapt`` command, which Lightning runs again per process).
    Shard records of an unfinished run of the same evaluation in ``<out>/shards`` are resumed (``fresh``:
    discarded); they are removed once the report is written."""
    from sceneadapt.eval.launch import LaunchConfig, Ranks, external_launcher
    from sceneadapt.eval.recipe import check_files, load_recipe
    from sceneadapt.eval.records import ShardStore, evaluation_manifest
    from sceneadapt.eval.runner import Evaluation

    t0 = time.perf_counter()
    recipe = load_recipe(recipe_path, overrides)
    if out:
        recipe = recipe.with_out(out)
    check_files(recipe, recipe_path)
    launch = LaunchConfig.from_options(device, devices, num_nodes, strategy)
    if launch.world_size > 1 and external_launcher() is None and not relaunchable:
        raise InputError("--devices", "several processes need the `sceneadapt evaluate` command (Lightning starts the "
                                      "others with its command line) or a launcher such as torchrun")
    ranks = Ranks(launch)
    if ranks.world_size > 1:
        plain = log
        log = lambda s: plain(f"[rank {ranks.rank}/{ranks.world_size}] {s}")  # noqa: E731
    out_dir = Path(recipe.out)
    check_output_dir(out_dir, ["results.json", "report.md", "report.html"])
    ev = Evaluation(recipe, device=str(ranks.device), log=log).load()
    ev.load_data()
    items = ev.work_items()
    store = ShardStore(out_dir / "shards")
    resolved = {"sampling precision": str(getattr(ev, "common", {}).get("autocast_dtype") or "fp32"),
                "device type": ranks.device.type}
    manifest = evaluation_manifest(recipe, resolved)
    if not fresh:
        store.check(manifest)  # read-only, in every process: a changed recipe stops before any process starts
    ranks.launch()
    done = ranks.share(ranks.phase(lambda: _prepare(store, manifest, items, fresh, log) if ranks.rank == 0 else []),
                       [it.key for it in items])
    todo = [it for it in items if it.key not in done]
    mine = assign(todo, ranks.world_size)[ranks.rank]
    t_run = time.perf_counter()
    ranks.phase(lambda: _run_shards(ev, mine, store, manifest.digest, log))
    if ranks.rank != 0:
        return None, {}
    ev.timings["run_s"] = time.perf_counter() - t_run
    run_info = {"world_size": ranks.world_size, "num_nodes": launch.num_nodes, "launcher": external_launcher() or "sceneadapt",
                "shards": len(items), "resumed_shards": len(done)}
    with staged_output(out_dir) as stage:  # the report set appears whole or not at all
        results, paths = _run_into(ev, items, store, manifest.digest, recipe, recipe_path, str(ranks.device), stage,
                                   out_dir, t0, run_info)
    store.clear()  # the samples/ files hold every record now
    return results, {k: out_dir / Path(p).relative_to(stage) for k, p in paths.items()}


def _prepare(store, manifest, items, fresh: bool, log) -> list[str]:
    """Rank 0, before any shard runs: start over (``fresh``) or check and keep the records found; write the
    manifest. Returns the keys of the shards already done (each record read and its checksum verified)."""
    if fresh:
        store.clear()
    store.check(manifest)
    store.write_manifest(manifest)
    keys = {it.key for it in items}
    done = sorted(keys & store.existing())
    for key in done:
        store.read(key, manifest.digest)  # a damaged record stops the run here, by name
    if done:
        log(f"resuming: {len(done)} of {len(items)} shards are done already ({store.folder})")
    return done


def _run_shards(ev, mine, store, digest: str, log) -> None:
    """This rank's shards, each record written the moment it is finished."""
    from sceneadapt.eval.shard import Progress

    progress = Progress(mine, log)
    for item in mine:
        t0 = time.perf_counter()
        parts, info = ev.run_item(item)
        store.write(item.key, parts, digest, info)
        progress.finished(item, time.perf_counter() - t0)


def _run_into(ev, items, store, digest, recipe, recipe_path, device: str, stage: Path, out_dir: Path, t0: float,
              run_info: dict) -> tuple[dict, dict]:
    """Join the shard records and write every file of the report into ``stage`` (``out_dir`` is where they will live)."""
    from sceneadapt.eval.assemble import assemble

    t_merge = time.perf_counter()
    tables = assemble(ev, items, lambda it: store.read(it.key, digest), stage)
    results = results_of(ev, tables, recipe_path, device, out_dir, run_info)
    ev.timings["merge_s"] = time.perf_counter() - t_merge
    results["timings"] = {**{k: round(v, 3) for k, v in ev.timings.items()}, "total_s": round(time.perf_counter() - t0, 3)}
    return results, write_results(results, stage)


def results_of(ev, tables: dict, recipe_path, device: str, out_dir: Path, run_info: dict) -> dict:
    """``results.json``'s content (timings aside) from an evaluation's joined ``tables``, its claims checked."""
    from sceneadapt.eval.claims import check_claims

    recipe, n = ev.recipe, ev.num_per_replication()
    results = {
        "format": FORMAT, "version": VERSION, "recipe_path": str(recipe_path), "recipe": recipe.to_dict(),
        "seed": recipe.protocol.seed, "versions": _versions(), "machine": _machine(device),
        "protocol": {"replications": recipe.protocol.replications, "num_samples": n,
                     "max_frames": ev.max_frames, "local_grid": ev.grid_spec.to_dict(),
                     "interval": "1.96 * std / sqrt(replications), std with ddof 0 (T2M protocol)",
                     "r_precision_batch": 32, "diversity_pairs": min(recipe.protocol.diversity_pairs, n - 1),
                     "fid_reference": "ground-truth test motions of the same entries (real row: training motions)",
                     "seeds": "one per (replication, entry), the same in every row (common random numbers), "
                              "whatever the number of processes (eval/shard.py)"},
        "evalset": {"path": recipe.evalset.path, "entries": len(ev.real.entries), "dropped": ev.real.dropped},
        "tables": tables, "notes": ev.notes, "run": run_info,
    }
    results["precision"] = precision_of(ev, tables, device)
    results["claims"] = check_claims(tables["scene_t2m"], tables["inbetween"], tables["scene_inbetween"], tables["probes"])
    if recipe.save_joints:  # the viewer plays the saved world joints of the Table 1 rows side by side
        results["viewer"] = f"sceneadapt view {out_dir}"
    return results


def precision_of(ev, tables: dict, device: str) -> dict:
    """``{"sampled": sampling record or None (no model rows), "trained": {model file: training record or
    None}}``: what the rows were sampled in here, and what each row's file records it was trained in
    (:mod:`sceneadapt.precision`; None: a file written without the record)."""
    from sceneadapt.precision import sampling_record

    common = getattr(ev, "common", None)
    sampled = None if common is None else sampling_record(ev.recipe.sampling.mode, common.get("autocast_dtype"), device)
    trained: dict[str, dict | None] = {}
    for rows in tables.values():
        for row in rows if isinstance(rows, list) else []:
            source = row.get("source") if isinstance(row, dict) else None
            if source and source not in trained:
                trained[source] = _trained_in(str(source))
    return {"sampled": sampled, "trained": trained}


def _trained_in(source: str) -> dict | None:
    """A model file's training record; None for one without it, or one no longer there to read."""
    from sceneadapt.adapters.io import adapter_precision, read_adapter_config
    from sceneadapt.stages.checkpoint import checkpoint_precision

    try:
        if source.endswith(".safetensors"):
            return adapter_precision(read_adapter_config(source))
        return checkpoint_precision(source)
    except InputError:
        return None


def write_results(results: dict, stage: Path) -> dict:
    """The report (markdown, HTML, plots) and ``results.json`` into ``stage``; the report's paths."""
    from sceneadapt.eval.report import write_report

    paths = write_report(results, stage)
    with atomic_write(stage / "results.json", "w") as f:
        json.dump(results, f, indent=1, allow_nan=False)
        f.write("\n")
    return paths

