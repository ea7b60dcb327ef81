"""Shard records -> the rows' per-sample files and metrics: the tables of ``results.json`` (rank 0 alone).

Every row's record of a replication is its shards' parts joined in batch order (as one process computed
them), saved as ``samples/<row>_rep<r>.npz``, and its metrics computed once from it
(:func:`~sceneadapt.eval.registry.record_metrics`). That is the reduction across ranks: the per-sample
arrays are every metric's sufficient statistics (the torchmetrics states of :mod:`sceneadapt.metrics` are
their concatenation), so the numbers equal one process's whatever the world size.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path
from typing import Any, Callable

import numpy as np

from sceneadapt.eval.per_sample import concat_records
from sceneadapt.eval.rows import Role, Row
from sceneadapt.eval.registry import RecordContext, record_metrics
from sceneadapt.eval.shard import WorkItem
from sceneadapt.io import atomic_write

Reader = Callable[[WorkItem], tuple[dict[str, dict[str, np.ndarray]], dict]]


def slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name.lower()).strip("_")


def save_sample(out: Path, name: str, rec: dict[str, np.ndarray]) -> str:
    """``samples/<name>.npz`` under ``out`` (written atomically, read back without pickle); its relative path."""
    rel = f"samples/{name}.npz"
    with atomic_write(out / rel) as f:
        np.savez(f, **rec)
    return rel


def finish(ev, out: Path, row, rep: int, rec: dict, reference: str | None, ref_emb) -> None:
    """Save ``row``'s record of replication ``rep`` and append its metrics (FID against ``ref_emb``)."""
    name = save_sample(out, f"{slug(row.name)}_rep{rep}", rec)
    row.files.append({"record": name, "fid_reference": reference})
    metrics = record_metrics(rec, RecordContext(ref_emb, ev.recipe.protocol.seed + rep, ev.recipe.protocol.diversity_pairs))
    row.per_rep.append({k: (v if math.isfinite(v) else None) for k, v in metrics.items()})


def join_parts(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """A row's batch parts of one replication -> its record: arrays concatenated (``colliding_offsets`` rebuilt),
    world joints padded to the longest batch, ``seconds`` summed (absent when no part was timed)."""
    parts = [dict(p) for p in parts]
    seconds = [float(p.pop("seconds")) for p in parts if "seconds" in p]
    joints = [j for p in parts for j in p.pop("world_joints", [])]
    rec = concat_records(parts)
    if joints:
        T = max(len(j) for j in joints)
        rec["world_joints"] = np.stack([np.pad(j, ((0, T - len(j)), (0, 0), (0, 0))) for j in joints])
    if seconds:
        rec["seconds"] = np.array(math.fsum(seconds))
    return rec


def assemble(ev, items: list[WorkItem], read: Reader, out: Path) -> dict[str, Any]:
    """The tables of ``results.json`` from every shard's record (``read(item)``), sample files written under ``out``."""
    from sceneadapt.eval.probes import evaluation_probes

    r = ev.recipe
    groups: dict[tuple, list[WorkItem]] = {}
    for it in items:
        groups.setdefault((it.kind, it.row, it.rep), []).append(it)

    def parts_of(kind: str, row: int, rep: int) -> list[dict]:
        return [read(it)[0]["part"] for it in sorted(groups.get((kind, row, rep), []), key=lambda i: i.batch)]

    real_row = Row("Real motion (test vs train)", Role.REAL, "scene")
    shuffled = Row("Real motion, features shuffled across clips", Role.SHUFFLED, "scene")
    time_shuffled = Row("Real motion, frames shuffled in time", Role.SHUFFLED_TIME, "scene")
    gt_row = Row("Ground truth", Role.GT, "inbetween")
    for rep in range(r.protocol.replications):
        real_ref = None  # the real row's record, named as the FID reference of the generated rows
        if r.real_motion:
            (real_item,) = groups[("real", -1, rep)]
            parts = read(real_item)[0]
            if "train_ref" not in parts:  # a world check: scene metrics only
                finish(ev, out, real_row, rep, parts["real"], None, None)
            else:
                train = parts["train_ref"]["motion_emb"]
                train_ref = save_sample(out, f"real_train_rep{rep}", parts["train_ref"])
                finish(ev, out, real_row, rep, parts["real"], train_ref, train)
                real_ref = real_row.files[-1]["record"]
                for row, name in ((shuffled, "shuffled"), (time_shuffled, "time_shuffled"), (gt_row, "gt")):
                    if name in parts:
                        finish(ev, out, row, rep, parts[name], train_ref, train)
        for kind, rows in (("scene", ev.scene_rows), ("inbetween", ev.inbetween_rows)):
            for i, row in enumerate(rows):
                if (kind, i, rep) not in groups:  # a row that runs on fewer replications (dno.replications)
                    continue
                rec = join_parts(parts_of(kind, i, rep))
                row.seconds += float(rec["seconds"])
                finish(ev, out, row, rep, rec, real_ref, ev.real_emb[rec["entry"]])
        if ev.scene_ib is not None and ev.scene_ib.has_clips:
            for i, row in enumerate(ev.scene_ib.rows):
                rec = join_parts(parts_of("table4", i, rep))
                row.seconds += float(rec.get("seconds", 0.0))
                finish(ev, out, row, rep, rec, None, None)
    real = [real_row] + ([shuffled, time_shuffled] if ev.embedder is not None else [])
    scene = (real if r.real_motion else []) + ev.scene_rows
    inbetween = ([gt_row] + ev.inbetween_rows) if ev.inbetween_rows else []
    probes = [row for it in items if it.kind == "probes" for row in read(it)[1]["rows"]]
    view = copy.copy(ev)  # the paired D(∅,S) − D(∅,S′) difference reads the joined records; nothing samples again
    view.recipe = dataclasses.replace(r, probes=dataclasses.replace(r.probes, enabled=False))
    return {"scene_t2m": [x.result() for x in scene], "inbetween": [x.result() for x in inbetween],
            "scene_inbetween": ev.scene_ib.results() if ev.scene_ib is not None else [],
            "probes": probes + evaluation_probes(view, out)}
