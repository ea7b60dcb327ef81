"""The evaluation report: the paper's tables from ``results.json`` (mean ± 95% interval), plots
(matplotlib, Agg backend) and the claims section, as ``report.md`` and a self-contained-but-for-
its-PNGs ``report.html`` next to the plots.

Everything is read from the run's ``results.json`` and the per-sample arrays under ``samples/``;
nothing is typed in by hand.
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any

import numpy as np

from sceneadapt.eval import figures
from sceneadapt.eval.figures import role_row, sweep_rows
from sceneadapt.eval.registry import digits, table_columns
from sceneadapt.eval.rows import Role
from sceneadapt.io import atomic_path, atomic_write

MAIN_COLUMNS = ("rp3", "fid", "cfr", "mmp", "jcr", "grid_coverage", "seconds_per_sample")


def cell(metric: dict | None, digits: int = 3) -> str:
    """``mean ± ci`` (``–`` where the row has no such number; no interval for one replication)."""
    if not metric or metric.get("mean") is None:
        return "–"
    n = sum(v is not None for v in metric.get("values", []))
    return f"{metric['mean']:.{digits}f}" + (f" ± {metric['ci']:.{digits}f}" if n > 1 else "")


def table_rows(rows: list[dict], columns) -> tuple[list[str], list[list[str]]]:
    """Header and cells of ``rows`` under ``columns`` (``(key, label)``: a table's :func:`table_columns`)."""
    head = ["Method"] + [label for _, label in columns]
    body = [[r["name"]] + [cell(r["metrics"].get(key), digits(key)) for key, _ in columns] for r in rows]
    return head, body


def markdown_table(head: list[str], body: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + [":-:"] * (len(head) - 1)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines)


def html_table(head: list[str], body: list[list[str]]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    trs = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in body)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{trs}</tbody></table>"


def main_table(results: dict) -> str:
    """The compact Table 1 the CLI prints (R-P@3, FID, CFR, MMP, JCR, grid coverage, s/sample), and Table 4
    when the run has it."""
    cols = [c for c in table_columns("scene_t2m") if c[0] in MAIN_COLUMNS]
    text = markdown_table(*table_rows(results["tables"]["scene_t2m"], cols))
    if results["tables"].get("scene_inbetween"):
        text += "\n\nTable 4 (scene-aware inbetweening):\n" + markdown_table(
            *table_rows(results["tables"]["scene_inbetween"], table_columns("scene_inbetween")))
    return text


def claims_table(claims: list[dict]) -> tuple[list[str], list[list[str]]]:
    """The claims as one table: claim, metric, threshold, measured (the evidence), verdict."""
    head = ["Claim", "Metric", "Threshold", "Measured", "Verdict"]
    return head, [[c["claim"], c.get("metric", ""), c.get("threshold", ""), c["evidence"], c["status"]] for c in claims]


# --------------------------------------------------------------------------- plots
def _plot_vs_ws(results: dict, keys: list[tuple[str, str]], path: Path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sweep = sweep_rows(results)
    if len(sweep) < 2:
        return False
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.4))
    ws = [r["w_s"] for r in sweep]
    for ax, (key, label) in zip(np.atleast_1d(axes), keys):
        mean = [r["metrics"][key]["mean"] for r in sweep]
        ci = [r["metrics"][key]["ci"] for r in sweep]
        ax.errorbar(ws, mean, yerr=ci, marker="o", capsize=3, label="SceneAdapt")
        for role, style, name in ((Role.STAGE0, "--", "MDM (Stage 0)"), (Role.REAL, ":", "real motion")):
            ref = role_row(results, role)
            if ref and ref["metrics"].get(key, {}).get("mean") is not None:
                m = ref["metrics"][key]
                ax.axhline(m["mean"], ls=style, color="gray" if role == Role.REAL else "C1", label=name)
                ax.axhspan(m["mean"] - m["ci"], m["mean"] + m["ci"], color="C1" if role == Role.STAGE0 else "gray", alpha=0.12)
        ax.set_xlabel("scene guidance $w_s$")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return True


def _plot_depth_histogram(results: dict, out: Path, path: Path) -> bool:
    """Per-frame max penetration depth over colliding frames (Supplementary "Distribution of
    Penetration-Depth"), all replications pooled."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in ([role_row(results, Role.STAGE0)] + sweep_rows(results)) if r]
    depths = {}
    for r in rows:
        parts = []
        for f in r["files"]:
            with np.load(out / f["record"], allow_pickle=False) as z:
                parts.append(z["colliding_depth"])
        depths[r["name"]] = np.concatenate(parts) if parts else np.zeros(0)
    if not any(d.size for d in depths.values()):
        return False
    top = max(float(d.max()) for d in depths.values() if d.size)
    bins = np.linspace(0.0, max(top, 0.05), 40)
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for name, d in depths.items():
        ax.hist(d, bins=bins, histtype="step", linewidth=1.4, label=f"{name} ({d.size} frames)")
    ax.set_xlabel("per-frame max penetration depth over colliding frames (m)")
    ax.set_ylabel("frames")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return True


# --------------------------------------------------------------------------- documents
def _text_kind_table(split: list[dict]) -> tuple[list[str], list[list[str]]]:
    def cell(v: tuple[float | None, int]) -> str:
        return "–" if v[0] is None else f"{v[0]:.3f} ({v[1]})"

    def metres(v: float | None) -> str:
        return "–" if v is None else f"{v:.2f}"

    return ["Method", "CFR, locomotion texts (samples)", "CFR, in-place texts (samples)",
            "displacement, locomotion (m)", "displacement, in-place (m)"], \
        [[r["name"], cell(r["locomotion"]), cell(r["in_place"]), metres(r["displacement"]["locomotion"]),
          metres(r["displacement"]["in_place"])] for r in split]


def _sections(results: dict, plots: dict[str, str], text_kinds: list[dict] | None = None) -> list[tuple[str, Any]]:
    """(kind, payload) blocks shared by the Markdown and HTML writers."""
    r, t = results["recipe"], results["tables"]
    proto = results["protocol"]
    blocks: list[tuple[str, Any]] = [("h1", "SceneAdapt evaluation report")]
    sm, ev = r["sampling"], r["evaluator"] or {}
    spacing = "" if sm.get("spacing", "uniform") == "uniform" else f" ({sm['spacing']} spacing)"
    if sm.get("keyframe_warp", "none") != "none":
        spacing += f", x̂0 warped through the keyframes ({sm['keyframe_warp']} channels)"
    if sm.get("anchor_start", False):
        spacing += ", every sample's first frame anchored at its start pose"
    models = (f"{sm['steps']} {sm['sampler'].upper()} steps{spacing}, w_t = {sm['w_t']:g}; evaluator {ev.get('kind')} ({ev.get('path')})"
              if r.get("stage0") is not None else "no model rows (a world check: real motion at the start poses)")
    cap = f", clips of at most {proto['max_frames']} frames" if "max_frames" in proto else ""
    blocks.append(("p", f"Evaluation set {r['evalset']['path']} ({results['evalset']['entries']} usable entries{cap}); "
                        f"{proto['replications']} replication(s) × {proto['num_samples']} samples, seed {r['protocol']['seed']}; "
                        f"{models}. Cells are mean ± 95% interval (1.96·std/√reps) over replications. "
                        f"Total wall time {results['timings']['total_s']:.0f} s on {results['machine']['summary']}."))
    blocks.append(("p", precision_line(results)))
    blocks.append(("h2", "Table 1: scene-aware text-to-motion"))
    blocks.append(("p", "Real-motion rows judge the evaluator, all three against real training motions: real test "
                        "motions (FID should be small, R-P high), the same clips with every feature channel shuffled "
                        "across clips and frames (FID should be large), and with their frames shuffled in time "
                        "(poses kept, motion destroyed: how much the evaluator sees temporal order). Generated rows' "
                        "FID is against the ground-truth clips of the same entries. Real test motions are placed at "
                        "the same start poses, so their CFR is that of scene-unaware real motion. R-P in batches of "
                        "32 (chance: top-1 0.031, top-3 0.094). \"in grid\": the share of frames whose pelvis lies "
                        "inside the local scene grid the scene model sees."))
    blocks.append(("table", table_rows(t["scene_t2m"], table_columns("scene_t2m"))))
    for key, caption in (("tradeoff", "Scene guidance: CFR against R-P top-3, one point per w_s (95% intervals)"),
                         ("scene_vs_ws", "CFR / MMP / JCR versus w_s"), ("text_vs_ws", "R-P top-3 and FID versus w_s"),
                         ("family_cfr", "CFR per action family"),
                         ("entry_in_room", "One evaluation entry at the lowest and the highest w_s, in its room (the entry where "
                                           "they differ most: an illustration, not a typical case)"),
                         ("depth_hist", "Penetration depth over colliding frames")):
        if key in plots:
            blocks.append(("img", (plots[key], caption)))
    if text_kinds:
        blocks.append(("p", "CFR split by the entry's text: texts that move the body (locomotion) and texts that keep "
                            "it in place, frames pooled over replications. Scene guidance can lower the first and raise "
                            "the second (in-place texts that start to walk), which cancel in the pooled CFR. Displacement: the mean "
                            "horizontal distance from the pelvis's first to its last position (real motion: how far the "
                            "texts ask to go), so a lower CFR that comes with less travel shows as such. The no-text "
                            "rows (D(∅,∅), D(∅,S): the two ends of the scene term; D(∅,S′): D(∅,S) given another room's grid, "
                            "scored in the entry's own room) are split by the entry's text as well, which they do not see."))
        blocks.append(("table", _text_kind_table(text_kinds)))
    if t["inbetween"]:
        blocks.append(("h2", "Table 3: motion inbetweening"))
        blocks.append(("p", f"Ground-truth test clips with keyframes every {r['inbetween']['keyframe_stride']} frames (random "
                            "phase; first and last frames always), no text: the same input for every row. MJPE in "
                            "metres (root-rel.: every frame's pelvis at the origin, so a wrong pose shows apart from a "
                            "misplaced root); foot skating (GMD) and skating ratio (both feet) as fractions of transitions."))
        blocks.append(("table", table_rows(t["inbetween"], table_columns("inbetween"))))
    if t.get("scene_inbetween"):
        blocks.append(("h2", "Table 4: scene-aware inbetweening"))
        blocks.append(("p", f"Scene clips of the TRUMANS {r['scene_inbetween']['split']} split with keyframes every "
                            f"{r['scene_inbetween']['keyframe_stride']} frames (Stage 2's stride; random phase, first and last frames "
                            "always), no text; Stage 2 samples with its scene (w_t = 0) and Stage 1 without. Each clip is "
                            "placed back with its own start pose and scored against its own scene."))
        blocks.append(("table", table_rows(t["scene_inbetween"], table_columns("scene_inbetween"))))
    if t.get("probes"):
        from sceneadapt.eval.probes import probe_table

        pr = r.get("probes") or {}
        blocks.append(("h2", "Does the model read the room? Probes"))
        blocks.append(("p", "Each probe changes one thing of the grid SceneAdapt samples with and keeps the seeds "
                            f"(w_s = {pr.get('w_s', '–')}, caption {pr.get('caption', '')!r}; eval/probes.py). Obstacle: "
                            f"starts with a free corridor ahead, a goal pose {pr.get('goal_distance', '–')} m ahead, the same "
                            f"grid with and without a box {pr.get('box_distance', '–')} m ahead on the line; the box "
                            "collisions against the same sampling at w_s = 0 (no scene). Turned room: each start's grid "
                            "turned 180° about it. This room vs another: the no-text rows D(∅,S) and D(∅,S′) paired by "
                            "entry and replication."))
        blocks.append(("table", probe_table(t["probes"])))
    blocks.append(("h2", "Claims"))
    blocks.append(("claims", results["claims"]))
    if results.get("notes"):
        blocks.append(("h2", "Notes"))
        blocks.append(("list", results["notes"]))
    if results.get("viewer"):
        blocks.append(("link", ("viewer.html", f"Play the samples in their scenes: `{results['viewer']}` writes "
                                               "viewer.html next to this report.")))
    v = results["versions"]
    blocks.append(("p", f"sceneadapt {v['sceneadapt']}, torch {v['torch']}, lightning {v['lightning']}, numpy "
                        f"{v['numpy']}; per-sample arrays under samples/, all numbers in results.json."))
    return blocks


def precision_line(results: dict) -> str:
    """The report's precision line: what the rows were sampled in here, and what each model file records it
    was trained in, files grouped by record ("not recorded": a file, or a results.json, without one)."""
    from sceneadapt.precision import describe_sampling, describe_training

    record = results.get("precision")
    if not isinstance(record, dict):
        return "Precision: not recorded."
    sampled = "no model rows sampled" if record.get("sampled") is None else describe_sampling(record["sampled"])
    by_record: dict[str, list[str]] = {}
    for source, trained in (record.get("trained") or {}).items():
        by_record.setdefault(describe_training(trained), []).append(str(source))
    trained = "; ".join(f"{what} ({', '.join(files)})" for what, files in by_record.items())
    return f"Precision: {sampled}." + (f" Trained in: {trained}." if trained else "")


def _markdown(blocks) -> str:
    out = []
    for kind, x in blocks:
        if kind in ("h1", "h2"):
            out.append(("# " if kind == "h1" else "## ") + x)
        elif kind == "p":
            out.append(x)
        elif kind == "table":
            out.append(markdown_table(*x))
        elif kind == "img":
            out.append(f"![{x[1]}]({x[0]})")
        elif kind == "list":
            out.append("\n".join(f"- {s}" for s in x))
        elif kind == "link":
            out.append(f"{x[1]} ([{x[0]}]({x[0]}))")
        elif kind == "claims":
            out.append(markdown_table(*claims_table(x)))
    return "\n\n".join(out) + "\n"


STYLE = ("body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
         "table{border-collapse:collapse;font-size:13px;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 6px;"
         "text-align:center}td:first-child{text-align:left}th{background:#f3f3f3}img{max-width:100%}"
         ".reproduced{color:#1a7f37}.not-reproduced{color:#b42318}.not-evaluated{color:#777}.within-noise{color:#9a6700}")


def _html(blocks) -> str:
    out = []
    for kind, x in blocks:
        if kind in ("h1", "h2"):
            out.append(f"<{kind}>{html.escape(x)}</{kind}>")
        elif kind == "p":
            out.append(f"<p>{html.escape(x)}</p>")
        elif kind == "table":
            out.append(html_table(*x))
        elif kind == "img":
            out.append(f'<figure><img src="{html.escape(x[0])}" alt="{html.escape(x[1])}">'
                       f"<figcaption>{html.escape(x[1])}</figcaption></figure>")
        elif kind == "list":
            out.append("<ul>" + "".join(f"<li>{html.escape(s)}</li>" for s in x) + "</ul>")
        elif kind == "link":
            out.append(f'<p>{html.escape(x[1])} (<a href="{html.escape(x[0])}">{html.escape(x[0])}</a>)</p>')
        elif kind == "claims":
            head, body = claims_table(x)
            th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
            trs = "".join("<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in r[:-1])
                          + f'<td class="{r[-1].lower().replace(" ", "-")}"><b>{html.escape(r[-1])}</b></td></tr>' for r in body)
            out.append(f"<table><thead><tr>{th}</tr></thead><tbody>{trs}</tbody></table>")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>SceneAdapt evaluation</title>"
            f"<style>{STYLE}</style></head><body>{''.join(out)}</body></html>\n")


def write_report(results: dict, out: str | Path) -> dict[str, Path]:
    """Write ``report.md``, ``report.html`` and the PNG plots into ``out``; returns their paths."""
    out = Path(out)
    plots: dict[str, str] = {}
    if _plot_vs_ws(results, [("cfr", "CFR"), ("mmp", "MMP (m)"), ("jcr", "JCR")], out / "scene_vs_ws.png"):
        plots["scene_vs_ws"] = "scene_vs_ws.png"
    if _plot_vs_ws(results, [("rp3", "R-P top-3"), ("fid", "FID")], out / "text_vs_ws.png"):
        plots["text_vs_ws"] = "text_vs_ws.png"
    if _plot_depth_histogram(results, out, out / "penetration_depth.png"):
        plots["depth_hist"] = "penetration_depth.png"
    if figures.plot_tradeoff(results, out / "tradeoff.png"):
        plots["tradeoff"] = "tradeoff.png"
    if figures.plot_family_cfr(results, out, out / "family_cfr.png"):
        plots["family_cfr"] = "family_cfr.png"
    if figures.plot_entry_in_room(results, out, out / "entry_in_room.png"):
        plots["entry_in_room"] = "entry_in_room.png"
    blocks = _sections(results, plots, figures.cfr_by_text_kind(results, out))
    paths = {"markdown": out / "report.md", "html": out / "report.html"}
    with atomic_write(paths["markdown"], "w") as f:
        f.write(_markdown(blocks))
    with atomic_write(paths["html"], "w") as f:
        f.write(_html(blocks))
    return {**paths, **{k: out / v for k, v in plots.items()}}


def load_results(path: str | Path) -> dict:
    return json.loads(Path(path).read_text(encoding="utf-8"))
