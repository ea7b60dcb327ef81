"""The report's figures a reader would rather look at than read (matplotlib, Agg backend, PNG):

- the trade-off of scene guidance: CFR against R-P top-3, one point per w_s with both 95% intervals
  (the paper's trade-off plot), Stage 0 and real motion marked;
- CFR per action family, for real motion, Stage 0 and SceneAdapt at the lowest and highest w_s, where
  the world lists each clip's family (the embedded world's ``humanml3d/clips.csv``), and the same records
  split into locomotion and in-place texts (a table, :func:`cfr_by_text_kind`);
- one evaluation entry inside its room at the lowest and highest w_s, side by side: the room's
  footprint (occupancy over all heights, seen from above), the pelvis path, a few body poses, and the
  frames that collide.

Everything is read from ``results.json`` and the per-sample arrays the run saved; each function returns
False when the run lacks what it needs (no sweep, no families, no saved joints).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from sceneadapt.eval.rows import Role
from sceneadapt.io import atomic_path
from sceneadapt.metrics.functional import root_displacement

BONES = [(0, 1), (1, 4), (4, 7), (7, 10), (0, 2), (2, 5), (5, 8), (8, 11), (0, 3), (3, 6), (6, 9), (9, 12), (12, 15),
         (9, 13), (13, 16), (16, 18), (18, 20), (9, 14), (14, 17), (17, 19), (19, 21)]  # the T2M kinematic tree


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    _plt().close(fig)


def sweep_rows(results: dict) -> list[dict]:
    return sorted((r for r in results["tables"]["scene_t2m"] if r["role"] == Role.SCENEADAPT), key=lambda r: r["w_s"])


def role_row(results: dict, role: str) -> dict | None:
    return next((r for r in results["tables"]["scene_t2m"] if r["role"] == role), None)


def _mean_ci(row: dict, key: str) -> tuple[float, float] | None:
    m = row["metrics"].get(key)
    return None if not m or m.get("mean") is None else (m["mean"], m["ci"] or 0.0)


def plot_tradeoff(results: dict, path: Path) -> bool:
    """CFR (x) against R-P top-3 (y), one point per w_s with both intervals."""
    sweep = [r for r in sweep_rows(results) if _mean_ci(r, "cfr") and _mean_ci(r, "rp3")]
    if len(sweep) < 2:
        return False
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.6, 4.2))
    xs = [_mean_ci(r, "cfr") for r in sweep]
    ys = [_mean_ci(r, "rp3") for r in sweep]
    ax.errorbar([x[0] for x in xs], [y[0] for y in ys], xerr=[x[1] for x in xs], yerr=[y[1] for y in ys], marker="o",
                capsize=3, label="SceneAdapt")
    for r, (x, _), (y, _) in zip(sweep, xs, ys):
        ax.annotate(f"$w_s$={r['w_s']:g}", (x, y), textcoords="offset points", xytext=(5, 5), fontsize=8)
    for role, marker, name in ((Role.STAGE0, "s", "MDM (Stage 0)"), (Role.REAL, "*", "real motion")):
        ref = role_row(results, role)
        if ref and _mean_ci(ref, "cfr") and _mean_ci(ref, "rp3"):
            (x, dx), (y, dy) = _mean_ci(ref, "cfr"), _mean_ci(ref, "rp3")
            ax.errorbar([x], [y], xerr=[dx], yerr=[dy], marker=marker, ls="none", capsize=3, label=name)
    ax.set_xlabel("CFR ↓ (collision-frame ratio)")
    ax.set_ylabel("R-P top-3 ↑")
    ax.set_title("Scene guidance: collisions against text fidelity")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)
    return True


def _clip_table(results: dict) -> list[dict[str, str]] | None:
    csv_path = Path(results["recipe"]["data"].get("humanml3d") or "") / "clips.csv"
    if not csv_path.is_file():
        return None
    with open(csv_path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _pooled_cfr(results: dict, out: Path, rows: list[dict], group_of: dict[str, str]) -> dict[str, dict[str, np.ndarray]]:
    """``{row name: {group: [colliding frames, valid frames, samples, displacement sum (m), samples with
    joints]}}``, frames pooled over replications, each sample's group looked up by its text id (``"other"``
    when absent); rows without records are left out. A sample's displacement is its pelvis's horizontal
    start-to-end distance, read from the saved world joints (``save_joints``; else it counts 0 of 0)."""
    per_row: dict[str, dict[str, np.ndarray]] = {}
    for r in rows:
        acc: dict[str, np.ndarray] = {}
        for f in r["files"]:
            with np.load(out / f["record"], allow_pickle=False) as z:
                if "text_id" not in z.files or "colliding_frames" not in z.files:
                    break
                disp = root_displacement(z["world_joints"], z["lengths"]) if "world_joints" in z.files else None
                for i, (t, c, v) in enumerate(zip(z["text_id"], z["colliding_frames"], z["valid_frames"])):
                    key = group_of.get(str(t), "other")
                    d = (0.0, 0) if disp is None else (float(disp[i]), 1)
                    acc[key] = acc.get(key, np.zeros(5)) + (c, v, 1, *d)
        if acc:
            per_row[r["name"]] = acc
    return per_row


def _group_cfr(acc: dict[str, np.ndarray], group: str) -> float | None:
    """One group's CFR in a :func:`_pooled_cfr` row (colliding / valid frames); None without frames."""
    colliding, valid = acc.get(group, np.zeros(5))[:2]
    return float(colliding / valid) if valid else None


# Table 1's generated and real rows, ablations included (not the shuffled-real references)
_TEXT_KIND_ROLES = (Role.REAL, Role.STAGE0, Role.SCENEADAPT, Role.SCENE_TERM_NULL, Role.SCENE_TERM, Role.SCENE_TERM_OTHER,
                    Role.SCENE_EXTRA, Role.SINGLE_STAGE, Role.CLASS_TOKEN, Role.SPARSE_STRIDE, Role.TRIPLET_CONTROLNET,
                    Role.TRIPLET_SCENECO)


def cfr_by_text_kind(results: dict, out: Path) -> list[dict] | None:
    """CFR of each Table 1 row split by whether the entry's text moves the body (the world's ``locomotion``
    flag in ``clips.csv``) or keeps it in place: ``[{name, locomotion: (cfr, samples), in_place: (cfr, samples),
    displacement: {locomotion: m, in_place: m}}]`` (mean pelvis start-to-end distance; None without saved joints).

    Pooled CFR mixes effects of scene guidance that can cancel (benchmarks/RESULTS.md, "`make demo-full`"):
    fewer collisions on the way somewhere, less travel, and in-place texts that start to move. None when
    the world does not flag its clips."""
    table = _clip_table(results)
    if not table or "locomotion" not in table[0]:
        return None
    kind = {row["id"]: ("locomotion" if row["locomotion"] == "1" else "in_place") for row in table}
    rows = [r for r in results["tables"]["scene_t2m"] if r["role"] in _TEXT_KIND_ROLES]
    out_rows = []
    for name, acc in _pooled_cfr(results, out, rows, kind).items():
        split = {k: (_group_cfr(acc, k), int(acc[k][2]) if k in acc else 0) for k in ("locomotion", "in_place")}
        disp = {k: float(acc[k][3] / acc[k][4]) if k in acc and acc[k][4] else None for k in ("locomotion", "in_place")}
        out_rows.append({"name": name, **split, "displacement": disp})
    return out_rows or None


def family_order(per_row: dict[str, dict[str, np.ndarray]]) -> list[str]:
    """Every group of the :func:`_pooled_cfr` rows, the first row's (real motion's) highest CFR first; ties
    (the many in-place families at 0) by name, so a figure does not change with Python's string-hash seed."""
    first = next(iter(per_row.values()))
    return sorted({k for acc in per_row.values() for k in acc}, key=lambda k: (-(_group_cfr(first, k) or 0.0), k))


def plot_family_cfr(results: dict, out: Path, path: Path) -> bool:
    """CFR per action family (frames pooled over replications) for real motion, Stage 0 and the sweep's ends."""
    table = _clip_table(results)
    if table is None:
        return False
    families = {row["id"]: row["family"] for row in table}
    sweep = sweep_rows(results)
    rows = [r for r in [role_row(results, Role.REAL), role_row(results, Role.STAGE0)] + ([sweep[0], sweep[-1]] if sweep else []) if r]
    per_row = _pooled_cfr(results, out, rows, families)
    if not per_row:
        return False
    names = family_order(per_row)
    plt = _plt()
    # one row per family, bars side by side within it: a page-wide figure at any number of families
    fig, ax = plt.subplots(figsize=(8.0, 1.5 + 0.3 * len(names)))
    width = 0.8 / len(per_row)
    for j, (row, acc) in enumerate(per_row.items()):
        vals = [_group_cfr(acc, k) or 0.0 for k in names]
        ax.barh(np.arange(len(names)) + j * width, vals, width, label=row)
    ax.set_yticks(np.arange(len(names)) + 0.4 - width / 2, names, fontsize=8)
    ax.invert_yaxis()  # the family real motion collides most in on top
    ax.set_xlabel("CFR")
    ax.set_title("Collision-frame ratio per action family")
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    _save(fig, path)
    return True


def plot_entry_in_room(results: dict, out: Path, path: Path) -> bool:
    """One entry at the sweep's lowest and highest w_s, side by side, from above, in its room."""
    from sceneadapt.datamodules.trumans_release import TrumansRelease

    sweep = sweep_rows(results)
    if len(sweep) < 2 or not sweep[0]["files"] or not results["recipe"]["data"].get("trumans"):
        return False
    ends = [sweep[0], sweep[-1]]
    recs = []
    for r in ends:
        with np.load(out / r["files"][0]["record"], allow_pickle=False) as z:
            if "world_joints" not in z.files:
                return False
            recs.append({k: z[k] for k in ("entry", "lengths", "world_joints", "scene", "colliding_frames", "valid_frames")})
    # the entry the two rows differ on most in collisions: where guidance shows
    a, b = recs
    order_b = {int(e): k for k, e in enumerate(b["entry"])}
    shared = [(k, order_b[int(e)]) for k, e in enumerate(a["entry"]) if int(e) in order_b]
    if not shared:
        return False
    ka, kb = max(shared, key=lambda p: int(a["colliding_frames"][p[0]]) - int(b["colliding_frames"][p[1]]))
    release = TrumansRelease.open(results["recipe"]["data"]["trumans"])
    scene = str(a["scene"][ka])
    grid = release.occupancy(scene)
    sdf = release.sdf(scene)
    foot = grid.occupancy.any(axis=1)  # (X, Z) occupied at any height
    lo, hi = grid.layout.sample_bounds
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 6.0), sharey=True)
    import torch

    for ax, row, rec, k in zip(axes, ends, recs, (ka, kb)):
        ax.imshow(foot.T, origin="lower", extent=(lo[0], hi[0], lo[2], hi[2]), cmap="Greys", alpha=0.55)
        joints = rec["world_joints"][k, : int(rec["lengths"][k])]
        hit = (sdf.query(torch.from_numpy(np.ascontiguousarray(joints)).float()) < -0.02).any(-1).numpy()
        ax.plot(joints[:, 0, 0], joints[:, 0, 2], color="C0", lw=1.2)
        ax.scatter(joints[hit, 0, 0], joints[hit, 0, 2], s=6, color="C3", label=f"colliding frames ({int(hit.sum())})")
        for t in np.linspace(0, len(joints) - 1, 6).astype(int):
            for i, j in BONES:
                ax.plot(joints[t, [i, j], 0], joints[t, [i, j], 2], color="C3" if hit[t] else "C2", lw=0.8)
        ax.set_title(f"{row['name']}: CFR {hit.mean():.2f}", fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_aspect("equal")
        ax.legend(fontsize=7, loc="lower right")
    axes[0].set_ylabel("z (m)")
    fig.suptitle(f"Evaluation entry {int(a['entry'][ka])} in {scene}, seen from above (grey: furniture and walls);\n"
                 "chosen as the entry whose colliding frames differ most between the two, so not a typical one",
                 fontsize=9)
    fig.tight_layout()
    _save(fig, path)
    return True
