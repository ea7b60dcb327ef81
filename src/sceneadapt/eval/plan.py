"""``sceneadapt evaluate --plan``: what an evaluation recipe costs here and on N devices, before it runs.

The plan counts every row's samples (per replication and in all) from the same shards the run cuts
(:meth:`~sceneadapt.eval.runner.Evaluation.work_items`), then measures a short calibration on this machine
and scales it to them:

- **the recipe's files are all there** (a run that could start now): every row's shard code (sampling,
  scoring, embedding) on one calibration batch of up to 16 entries of the first replication, around the
  median length; Table 4's rows on up to 16 clips; the probes at 2 and 6 starts (a fixed part and a part per start); one replication's real
  rows in full; the metrics of one row's record at the run's size; the report by rendering two figures;
  loading as the plan loads, start-up as this process took. A row's estimate is its seconds per frame
  (batch size × padded length) times the frames of all its shards.
- **files are absent** (the paper recipe's placeholder paths): each absent model is an untrained stand-in
  of the default architecture and of its row's kind (the paper's: MDM 512 × 8, the default CaKey, SceneCo and
  voxel ViT; a ControlNet or a SceneCo on triplets for those rows; a CondMDI checkpoint of the stand-in Stage 0)
  and sampling alone is timed, on 2 clips of ``max_frames`` frames (HumanML3D's cap, so an upper bound), at up
  to 5 of the recipe's steps, scaled per step and per frame (DNO at one iteration in a stand-in room, scaled per
  iteration); what needs the data (scoring, real rows, Table 4, probes, loading, the report) is left out, and
  the plan says so (the stand-ins: :mod:`sceneadapt.eval.stand_ins`).

On N devices: the shards shared by :func:`~sceneadapt.eval.shard.assign` as the run shares them, each at its
calibrated time, plus start-up and loading (twice in a row when the command starts the other processes
itself), then rank 0's metrics and report. On a CPU, N processes share its cores, so the N-device figures
are for N machines (or GPUs) as fast as this one.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from sceneadapt.errors import InputError
from sceneadapt.eval import shard as S
from sceneadapt.eval.rows import Role
from sceneadapt.eval.stand_ins import STAND_IN_BATCH, short_dno, stand_in_data, stand_in_recipe, synthetic_batch

CAL_BATCH = 16
CAL_PROBES = (2, 6)  # starts the probes are timed at


@dataclass
class RowPlan:
    """One row of the plan: ``samples`` per replication, ``total`` over all, estimated ``seconds``."""

    name: str
    samples: int
    total: int
    seconds: float


@dataclass
class Plan:
    """The counts and the calibrated estimate of one recipe on this machine."""

    recipe_path: str
    setting: str
    rows: list[RowPlan]
    items: list[S.WorkItem]
    seconds: dict[str, float]  # shard key -> estimated seconds
    fixed: dict[str, float]  # start-up, loading, metrics, report (s)
    calibration_s: float
    notes: list[str] = field(default_factory=list)

    def total(self, processes: int = 1) -> float:
        """Estimated wall time with the shards on ``processes`` ranks as fast as the calibrated one."""
        f = self.fixed
        shards = S.makespan(self.items, processes, lambda it: self.seconds[it.key])
        # rank 0 starts and loads before it starts the others (which then start and load), every process builds its
        # scene grids and warms its models up alongside the others, rank 0 alone joins the records and reports
        start = (f["start-up"] + f["loading"]) * (1 if processes == 1 else 2)
        return start + f["scene grids"] + f["warm-up"] + shards + f["metrics"] + f["report"]


def _process_age() -> float:
    """Seconds since this process started (Linux /proc; 0 elsewhere): the start-up a run pays too."""
    try:
        with open("/proc/self/stat") as f:
            start = int(f.read().rsplit(")", 1)[1].split()[19]) / os.sysconf("SC_CLK_TCK")
        with open("/proc/uptime") as f:
            return max(0.0, float(f.read().split()[0]) - start)
    except (OSError, ValueError, IndexError):
        return 0.0


def _calibration_chunk(ev, size: int) -> np.ndarray:
    """Up to ``size`` entries of replication 0 around its median length."""
    ids, _ = ev.replication_entries(0, ev.num_per_replication())
    order = S.length_batches(ids, ev.real.lengths, len(ids))[0]
    k = min(size, ev.recipe.sampling.batch_size, len(order))
    start = max(0, min(len(order) - k, len(order) // 2 - k // 2))
    return order[start:start + k]


def _timed(fn) -> tuple[float, object]:
    """``(seconds, fn())``, a GPU's queued work included."""
    sync = torch.cuda.synchronize if torch.cuda.is_available() and torch.cuda.is_initialized() else (lambda: None)
    sync()
    t0 = time.perf_counter()
    out = fn()
    sync()
    return time.perf_counter() - t0, out


def _warm_up(ev, chunk: np.ndarray, seeds: list[int], full: bool) -> float:
    """Seconds of each model's first sampling call in a process (one entry), which a run pays once per process."""
    seen, total = set(), 0.0
    for row in ev.scene_rows + ev.inbetween_rows:
        if id(row.model) in seen:
            continue
        seen.add(id(row.model))
        one, s1 = chunk[:1], seeds[:1]
        if full:
            batch = (ev.scene_batch(one, s1, None if row.role in (Role.STAGE0, Role.DNO) else row.model) if row.table == "scene"
                     else ev.inbetween_batch(one, s1))
        else:
            batch = synthetic_batch(ev, row, one, s1)
        with torch.inference_mode():
            total += _timed(lambda: row.sample(batch))[0]  # noqa: B023
    return total


def _calibrate(ev, items: list[S.WorkItem], full: bool, folder: Path, steps_scale: float = 1.0) -> tuple[dict[str, float], dict[str, float]]:
    """Estimated seconds per shard and the fixed costs from timed calibration runs (module docstring); sampling
    times are multiplied by ``steps_scale`` (the run's steps over the calibration's)."""
    r = ev.recipe
    chunk = _calibration_chunk(ev, CAL_BATCH if full else STAND_IN_BATCH)
    seeds = S.entry_seeds(r.protocol.seed, 0, chunk)
    frames = S.batch_frames(ev.real.lengths[chunk])
    fixed = {"scene grids": _grid_seconds(ev, chunk) if full else 0.0, "warm-up": _warm_up(ev, chunk, seeds, full)}
    per_frame: dict[tuple[str, int], float] = {}
    parts: dict[tuple[str, int], dict] = {}  # calibration records, for the merge and report timing
    for kind, rows in (("scene", ev.scene_rows), ("inbetween", ev.inbetween_rows)):
        for i, row in enumerate(rows):
            if full:
                run = ev._scene_part if kind == "scene" else ev._inbetween_part
                seconds, parts[(kind, i)] = _timed(lambda: run(row, chunk, seeds))  # noqa: B023
                seconds *= steps_scale
            else:
                batch = synthetic_batch(ev, row, chunk, seeds)
                sample, scale = short_dno(ev) if row.role == Role.DNO else (row.sample, steps_scale)
                with torch.inference_mode():
                    seconds, _ = _timed(lambda: sample(batch))  # noqa: B023
                seconds *= scale
            per_frame[(kind, i)] = seconds / frames
    per_frame = _pooled(ev, per_frame)
    real_s, real_parts = _timed(lambda: ev._real_parts(0)) if full and r.real_motion else (0.0, None)
    t4: dict[int, float] = {}
    if full and ev.scene_ib is not None and ev.scene_ib.has_clips:
        size = min(CAL_BATCH, r.sampling.batch_size, len(ev.scene_ib.data))
        for i in range(len(ev.scene_ib.rows)):
            seconds, parts[("table4", i)] = _timed(lambda: ev.scene_ib.run_part(i, 0, 0, size))  # noqa: B023
            t4[i] = seconds / (size * ev.stage0.max_frames)
    out = {it.key: (per_frame[(it.kind, it.row)] * it.frames if it.kind in ("scene", "inbetween")
                    else t4.get(it.row, 0.0) * it.frames if it.kind == "table4" else real_s if it.kind == "real" else 0.0)
           for it in items}
    probe_rows: list[dict] = []
    probes = [it for it in items if it.kind == "probes"]
    if probes:  # a few sampling runs of probes.num starts each: a fixed part and a part per start, fitted at two sizes
        sizes = sorted({min(r.probes.num, k) for k in CAL_PROBES})
        times = []
        for num in sizes:
            view = copy.copy(ev)
            view.recipe = dataclasses.replace(r, probes=dataclasses.replace(r.probes, num=num))
            seconds, probe_rows = _timed(view._sampled_probes)
            times.append(seconds)
        per_start = max(0.0, (times[-1] - times[0]) / (sizes[-1] - sizes[0])) if len(sizes) > 1 else times[0] / sizes[0]
        out[probes[0].key] = max(times[-1], times[-1] + per_start * (r.probes.num - sizes[-1]))
    if full and parts:
        fixed.update(_merge_and_report_seconds(ev, items, parts, real_parts, probe_rows, folder))
    return out, fixed


def _pooled(ev, per_frame: dict[tuple[str, int], float]) -> dict[tuple[str, int], float]:
    """Each row's seconds per frame as the median over the rows that sample alike (the same model, the same
    guidance terms: SceneAdapt's w_s sweep, say), so one timing caught by a busy moment does not stand alone."""
    no_text = (Role.SCENE_TERM_NULL, Role.SCENE_TERM, Role.SCENE_TERM_OTHER)
    groups: dict[tuple, list[tuple[str, int]]] = {}
    for kind, rows in (("scene", ev.scene_rows), ("inbetween", ev.inbetween_rows)):
        for i, row in enumerate(rows):
            groups.setdefault((kind, id(row.model), "no text" if row.role in no_text else row.role), []).append((kind, i))
    return {k: float(np.median([per_frame[m] for m in members])) for members in groups.values() for k in members}


def _merge_and_report_seconds(ev, items, parts: dict, real_parts, probe_rows: list[dict], folder: Path) -> dict[str, float]:
    """Rank 0's tail, timed on a one-replication run of the calibration records (each tiled to the run's size):
    reading the shard records back, joining them, the metrics and the sample files (× the replications), then
    the report and ``results.json``."""
    from sceneadapt.eval.assemble import assemble, join_parts
    from sceneadapt.eval.evaluate import results_of, write_results
    from sceneadapt.eval.records import ShardStore

    r = ev.recipe
    n = ev.num_per_replication()
    store, digest = ShardStore(folder / "shards"), "calibration"
    mini = []
    for (kind, i), part in parts.items():
        size = len(ev.scene_ib.data) if kind == "table4" else n
        item = S.WorkItem(kind, i, 0, 0, "", 0.0)
        store.write(item.key, {"part": join_parts([part] * math.ceil(size / len(part["lengths"])))}, digest)
        mini.append(item)
    if real_parts is not None:
        mini.append(S.WorkItem("real", -1, 0, -1, "", 0.0))
        store.write(mini[-1].key, real_parts, digest)
    if any(it.kind == "probes" for it in items):
        mini.append(S.WorkItem("probes", -1, -1, -1, "", 0.0))
        store.write(mini[-1].key, {}, digest, {"rows": probe_rows})
    view = copy.copy(ev)
    view.recipe = dataclasses.replace(r, protocol=dataclasses.replace(r.protocol, replications=1))
    view.scene_rows = [copy.copy(row) for row in ev.scene_rows]  # fresh per-replication lists: the plan's rows stay as they are
    view.inbetween_rows = [copy.copy(row) for row in ev.inbetween_rows]
    for row in view.scene_rows + view.inbetween_rows:
        row.per_rep, row.files = [], []
    out = folder / "report"
    merge_s, tables = _timed(lambda: assemble(view, mini, lambda it: store.read(it.key, digest), out))
    results_s, results = _timed(lambda: results_of(view, tables, "plan", "cpu", out, {}))
    results["timings"] = {"total_s": 0.0}
    report_s = _timed(lambda: write_results(results, out))[0]
    return {"metrics": merge_s * r.protocol.replications, "report": results_s + report_s}


def _grid_seconds(ev, chunk: np.ndarray) -> float:
    """What a process spends once on scene geometry, from building it for ``chunk``: each room's SDF (per room of
    the run) and each entry's local grid in every grid spec the rows use (per entry of the run, partners too)."""
    rooms = sorted({ev.real.entries[i].scene for i in chunk})
    sdf_s = _timed(lambda: [ev.scenes.sdf(room) for room in rooms])[0] / len(rooms)
    specs = {row.model.grid_spec for row in ev.scene_rows if row.role not in (Role.STAGE0, Role.DNO)}
    grid_s = _timed(lambda: [ev.scenes.local_grids([ev.real.entries[i] for i in chunk], list(chunk), spec) for spec in specs])[0]
    n = ev.num_per_replication()
    used = set()
    for rep in range(ev.recipe.protocol.replications):
        used |= set(ev.replication_entries(rep, n)[0].tolist())
    if any(row.role == Role.SCENE_TERM_OTHER for row in ev.scene_rows):
        used |= set(ev.partners[sorted(used)].tolist())
    all_rooms = {ev.real.entries[i].scene for i in used}
    return sdf_s * len(all_rooms) + grid_s * len(used) / len(chunk)


def make_plan(recipe_path: str | Path, *, out: str | None = None, overrides: dict | None = None, device: str = "cpu",
              log=print) -> Plan:
    """Count a recipe's samples and estimate its time here from a short calibration (module docstring)."""
    from sceneadapt.checks import check_device
    from sceneadapt.eval.recipe import check_files, load_recipe
    from sceneadapt.eval.runner import Evaluation

    age, t_start = _process_age(), time.perf_counter()
    recipe = load_recipe(recipe_path, overrides)
    if out:
        recipe = recipe.with_out(out)
    check_device(device)
    notes: list[str] = []
    planned = recipe  # what the plan is for (a stand-in plan samples at fewer steps)
    try:
        check_files(recipe, recipe_path)
        full = True
    except InputError:  # an absent file or data folder: the stand-in plan
        if recipe.stage0 is None:  # a world check has no models to stand in for: its data must be there
            raise
        full = False
    with tempfile.TemporaryDirectory(prefix="sceneadapt-plan-") as tmp:
        folder = Path(tmp)
        if not full:
            recipe = stand_in_recipe(recipe, folder, notes)
        t0 = time.perf_counter()
        import lightning.fabric  # noqa: F401 - what a run imports to launch (its start-up)

        import_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        ev = Evaluation(recipe, device=device, log=lambda s: None).load(embedder=full)
        if full:
            ev.load_data()
        else:
            stand_in_data(ev)
        loading = time.perf_counter() - t0 if full else 0.0
        items = ev.work_items()
        notes += ev.notes
        log("calibrating ...")
        t_cal = time.perf_counter()
        seconds, fixed = _calibrate(ev, items, full, folder, planned.sampling.steps / recipe.sampling.steps)
        calibration_s = time.perf_counter() - t_cal
    fixed = {"start-up": (age + import_s) if full else 0.0, "loading": loading, "metrics": 0.0, "report": 0.0, **fixed}
    rows = _row_table(ev, items, seconds)
    r = planned.sampling
    setting = (f"{planned.protocol.replications} replication(s) × {ev.num_per_replication()} samples, {r.steps} {r.sampler} "
               f"steps, batch {r.batch_size}, on {device} ({_cpu_name()}, {os.cpu_count()} cores, torch threads "
               f"{torch.get_num_threads()})")
    notes.append(f"plan made in {time.perf_counter() - t_start:.0f} s, its calibration {calibration_s:.0f} s")
    return Plan(str(recipe_path), setting, rows, items, seconds, fixed, calibration_s, notes)


def _cpu_name() -> str:
    from sceneadapt.precision import cpu_model_name

    return cpu_model_name()


def _row_table(ev, items: list[S.WorkItem], seconds: dict[str, float]) -> list[RowPlan]:
    reps, n = ev.recipe.protocol.replications, ev.num_per_replication()
    by_label: dict[str, float] = {}
    for it in items:
        by_label[it.label] = by_label.get(it.label, 0.0) + seconds[it.key]
    rows = []
    if ev.recipe.real_motion:
        rows.append(RowPlan("real motion (real, shuffled, ground truth)", n, n * reps, by_label.get("real motion", 0.0)))
    for row in ev.scene_rows + ev.inbetween_rows:
        m, k = n, reps
        if row.role == Role.DNO:  # a subset of the entries, on the first dno.replications (eval/dno.py)
            m, k = min(ev.recipe.dno.num_samples, n), ev.recipe.dno.replications_of(reps)
        rows.append(RowPlan(row.name, m, m * k, by_label.get(row.name, 0.0)))
    if ev.scene_ib is not None and ev.scene_ib.has_clips:
        clips = len(ev.scene_ib.data)
        rows += [RowPlan(f"Table 4: {row.name}", clips, clips * reps, by_label.get(f"Table 4: {row.name}", 0.0))
                 for row in ev.scene_ib.rows]
    if any(it.kind == "probes" for it in items):
        rows.append(RowPlan("probes (obstacle, turned room, furniture only)", ev.recipe.probes.num, ev.recipe.probes.num,
                            by_label.get("probes", 0.0)))
    return rows


def format_plan(plan: Plan, processes: tuple[int, ...] = (1, 2, 4, 8)) -> str:
    from sceneadapt.eval.shard import _duration

    width = max(len(r.name) for r in plan.rows) + 2
    lines = [f"plan for {plan.recipe_path}: {plan.setting}",
             f"{'row':<{width}}{'samples/rep':>12}{'samples':>10}{'estimate':>12}"]
    for r in plan.rows:
        lines.append(f"{r.name:<{width}}{r.samples:>12}{r.total:>10}{_duration(r.seconds):>12}")
    total_samples = sum(r.total for r in plan.rows)
    lines.append(f"{'all rows':<{width}}{'':>12}{total_samples:>10}{_duration(sum(r.seconds for r in plan.rows)):>12}")
    lines.append("once: " + ", ".join(f"{k} {_duration(v)}" for k, v in plan.fixed.items()))
    lines.append(f"estimated time here, one process: {_duration(plan.total(1))}")
    lines.append("on N devices as fast as this one: " + ", ".join(f"{n}: {_duration(plan.total(n))}" for n in processes))
    lines += [f"note: {n}" for n in plan.notes]
    return "\n".join(lines)


def plan_main(recipe_path, *, out=None, overrides=None, device="cpu", devices=1, num_nodes=1, log=print) -> int:
    """Print the plan (``sceneadapt evaluate --plan``); the N-device line includes ``devices × num_nodes``."""
    plan = make_plan(recipe_path, out=out, overrides=overrides, device=device, log=log)
    print(format_plan(plan, tuple(sorted({1, 2, 4, 8, devices * num_nodes}))))
    return 0
