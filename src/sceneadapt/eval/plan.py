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
  the plan says so.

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
from types import SimpleNamespace

import numpy as np
import torch

from sceneadapt.errors import InputError
from sceneadapt.eval import shard as S
from sceneadapt.eval.rows import Role

CAL_BATCH, STAND_IN_BATCH, STAND_IN_STEPS = 16, 2, 5
CAL_PROBES = (2, 6)  # starts the probes are timed at
STAND_IN_ITERATIONS = 1  # DNO's iterations timed on stand-ins, scaled to the recipe's
# the roles of an extra scene row whose absent file gets a stand-in of its own kind (any other: SceneAdapt's)
SCENE_ROLE_STAND_INS = (Role.SINGLE_STAGE, Role.TRIPLET_CONTROLNET, Role.TRIPLET_SCENECO)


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


def _stand_ins(recipe, folder: Path, notes: list[str]):
    """``recipe`` with every absent model file replaced by an untrained stand-in of the default architecture
    (optional rows too: the plan counts the whole protocol), and the rows that need data switched off."""
    from sceneadapt.backbones import MDMConfig
    from sceneadapt.eval.recipe import StageCheckpoint
    from sceneadapt.stages import CondMDI, Inbetweening, SceneAware, TextToMotion
    from sceneadapt.stages.checkpoint import write_checkpoint

    def have(path) -> bool:
        return bool(path) and Path(path).exists()

    torch.manual_seed(0)
    absent: list[str] = []
    if not have(recipe.stage0):
        absent.append("stage0")
    stage0 = recipe.stage0 if have(recipe.stage0) else str(write_checkpoint(
        TextToMotion(text_encoder="hash:512", backbone=MDMConfig()), folder / "stage0.ckpt"))
    # each stand-in as its file's recipe trains it: Stage 2 on CaKey, the triplet baselines on the bare Stage 0
    # with the scene clips' captions (recipes/baseline_*.yaml), CondMDI the whole network (a stage checkpoint)
    builders = {
        "lora": lambda f: Inbetweening(base_ckpt=stage0, adapter="lora").save_adapter_file(f),
        "cakey": lambda f: Inbetweening(base_ckpt=stage0, adapter="cakey").save_adapter_file(f),
        "sceneadapt": lambda f: SceneAware(base_ckpt=stage0, adapters=stand_in("cakey")).save_adapter_file(f),
        Role.SINGLE_STAGE: lambda f: SceneAware(base_ckpt=stage0, adapters=None).save_adapter_file(f),
        Role.TRIPLET_CONTROLNET: lambda f: SceneAware(base_ckpt=stage0, adapter="controlnet",
                                                      scene_text=True).save_adapter_file(f),
        Role.TRIPLET_SCENECO: lambda f: SceneAware(base_ckpt=stage0, scene_text=True).save_adapter_file(f),
        Role.CONDMDI: lambda f: write_checkpoint(CondMDI(base_ckpt=stage0), f),
    }
    made: dict[str, str] = {}

    def stand_in(kind: str) -> str:
        if kind not in made:
            made[kind] = str(builders[kind](folder / (f"{kind}.ckpt" if kind == Role.CONDMDI else f"{kind}.safetensors")))
        return made[kind]

    def swap(key: str, path, kind: str):
        """``path``, or (absent) the stand-in of ``kind``, noted under ``key``; None stays None (no row)."""
        if not path or have(path):
            return path
        absent.append(key if key.endswith(kind) else f"{key} ({kind})")
        return stand_in(kind)

    def extra(rows, default: str, roles: tuple[str, ...] = ()):
        return [dataclasses.replace(x, adapters=swap(f"extra row {x.name!r}", x.adapters, x.role if x.role in roles else default),
                                    optional=False) for x in rows]

    sc, ib = recipe.scene, recipe.inbetween
    scene = dataclasses.replace(sc, sceneadapt=swap("scene.sceneadapt", sc.sceneadapt, "sceneadapt"),
                                extra=extra(sc.extra, "sceneadapt", SCENE_ROLE_STAND_INS))
    cm = ib.condmdi
    condmdi = None if cm is None else StageCheckpoint(swap("inbetween.condmdi", cm.path, Role.CONDMDI), cm.optional)
    inbetween = dataclasses.replace(ib, lora=swap("inbetween.lora", ib.lora, "lora"), cakey=swap("inbetween.cakey", ib.cakey, "cakey"),
                                    condmdi=condmdi, extra=extra(ib.extra, "cakey"))
    if absent:
        notes.append(f"absent, planned with untrained stand-ins of the default architecture: {', '.join(absent)}")
    notes.append("sampling alone is timed (the data is not read): scoring, the real rows, Table 4, the probes, "
                 "loading and the report are not in the estimate; clips assumed max_frames long (an upper bound)")
    if recipe.dno.enabled:
        notes.append(f"DNO timed at {min(recipe.dno.iterations, STAND_IN_ITERATIONS)} iteration(s) in a stand-in room and "
                     f"scaled to {recipe.dno.iterations} (an iteration about three sampling runs)")
    steps = min(recipe.sampling.steps, STAND_IN_STEPS)  # sampled at a few steps, scaled per step
    return dataclasses.replace(recipe, stage0=stage0, scene=scene, inbetween=inbetween, real_motion=False,
                               sampling=dataclasses.replace(recipe.sampling, steps=steps),
                               scene_inbetween=dataclasses.replace(recipe.scene_inbetween, enabled=False),
                               probes=dataclasses.replace(recipe.probes, enabled=False))


def _calibration_chunk(ev, size: int) -> np.ndarray:
    """Up to ``size`` entries of replication 0 around its median length."""
    ids, _ = ev.replication_entries(0, ev.num_per_replication())
    order = S.length_batches(ids, ev.real.lengths, len(ids))[0]
    k = min(size, ev.recipe.sampling.batch_size, len(order))
    start = max(0, min(len(order) - k, len(order) // 2 - k // 2))
    return order[start:start + k]


def _synthetic_batch(ev, row, chunk: np.ndarray, seeds: list[int]) -> dict:
    """A batch of ``len(chunk)`` clips of the assumed length for ``row`` (no data read): null text, empty grids."""
    from sceneadapt.datamodules.batch import sample_keyframe_mask

    B, T = len(chunk), int(ev.real.lengths[chunk].max())
    lengths = torch.full((B,), T, dtype=torch.long)
    batch = {"text": torch.zeros(B, ev.stage0.text_dim), "lengths": lengths, "seed": seeds, "chunk": chunk}
    if row.table == "scene" and row.role not in (Role.STAGE0, Role.DNO):  # DNO: Stage 0's model, its rooms by entry
        batch["grids"] = {row.model.grid_spec: torch.zeros(B, 1, *row.model.grid_spec.shape)}
    if row.table == "inbetween":
        batch["keyframes"] = torch.zeros(B, T, 263)
        batch["key_mask"] = sample_keyframe_mask(lengths, T, ev.recipe.inbetween.keyframe_stride, torch.Generator().manual_seed(0))
    return batch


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
            batch = _synthetic_batch(ev, row, one, s1)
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
                batch = _synthetic_batch(ev, row, chunk, seeds)
                sample, scale = _short_dno(ev) if row.role == Role.DNO else (row.sample, steps_scale)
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


def _short_dno(ev) -> tuple:
    """The DNO row's ``sample`` at :data:`STAND_IN_ITERATIONS` iterations (its sampler is DDIM at ``dno.ddim_steps``
    whatever the stand-in steps) and the factor to the recipe's iterations: each about three sampling runs (forward
    and backward), plus the final run, as :func:`~sceneadapt.eval.dno.dno_items` costs them."""
    from sceneadapt.eval.dno import dno_row

    spec = ev.recipe.dno
    k = min(spec.iterations, STAND_IN_ITERATIONS)
    view = copy.copy(ev)
    view.recipe = dataclasses.replace(ev.recipe, dno=dataclasses.replace(spec, iterations=k))
    return dno_row(view, ev.common).sample, (3 * spec.iterations + 1) / (3 * k + 1)


def _stand_in_room(device) -> tuple[SimpleNamespace, SimpleNamespace]:
    """An evaluation-set entry and scenes for the stand-in plan's DNO row (no data read): every entry at the
    middle of a 6 m × 6 m room holding one 1 m box, its SDF at 5 cm (a TRUMANS room's scale)."""
    from sceneadapt.scene.sdf import SDFGrid
    from sceneadapt.scene.voxel import OccupancyGrid

    occupancy = np.zeros((120, 40, 120), dtype=bool)
    occupancy[70:90, :20, 50:70] = True
    room = SDFGrid.from_occupancy(OccupancyGrid(occupancy, np.array([-3.0, 0.0, -3.0]), np.full(3, 0.05)), "solid").to(device)
    return SimpleNamespace(scene="stand-in room", x=0.0, z=0.0, heading=0.0), SimpleNamespace(sdf=lambda scene: room)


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
            recipe = _stand_ins(recipe, folder, notes)
        t0 = time.perf_counter()
        import lightning.fabric  # noqa: F401 - what a run imports to launch (its start-up)

        import_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        ev = Evaluation(recipe, device=device, log=lambda s: None).load(embedder=full)
        if full:
            ev.load_data()
        else:
            n = recipe.evalset.num or recipe.protocol.num_samples
            entry, ev.scenes = _stand_in_room(ev.device)
            ev.real = SimpleNamespace(entries=[entry] * n, lengths=np.full(n, int(ev.stage0.max_frames)), dropped=0)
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
            m, k = min(ev.recipe.dno.num_samples, n), min(ev.recipe.dno.replications or reps, reps)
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
