"""Does the scene model read the room? The probes of ``sceneadapt evaluate`` (eval/probes.py) over several
seeds, on an evaluation recipe's SceneAdapt model and evaluation set (diagnostic; no timing).

For each seed: the obstacle probe (a box on the straight line to a goal pose, with and without it, shifted
either way, against w_s = 0), the turned-room probe (the grid turned 180° about the start) and, in the
embedded world, the furniture-only probe (the grid against a walls-only grid), at the recipe's ``probes``
settings (``--ws``/``--num`` override them; ``--adapters`` probes another Stage 2 file). Tune on a recipe whose evaluation set
is built from val; the test entries are the report's.

    PYTHONPATH=src .venv/bin/python benchmarks/bench_scene_probes.py -c my_val_recipe.yaml --seeds 0 1 2
"""

from __future__ import annotations

import argparse

import torch

from sceneadapt.eval.probes import PROBE_LABELS, run_probes
from sceneadapt.eval.recipe import load_recipe
from sceneadapt.eval.rows import Role
from sceneadapt.eval.runner import Evaluation


def probe_runs(recipe: str, seeds: list[int], overrides: dict) -> list[dict]:
    """One :func:`~sceneadapt.eval.probes.run_probes` result per seed (the model and data loaded once)."""
    # the probes need no other row
    r = load_recipe(recipe, {**overrides, "scene.scene_term": False, "probes.enabled": True,
                             "scene.extra": [], "w_s": [1.0]})
    ev = Evaluation(r, log=lambda *_: None).load()
    ev.load_data()
    row = next(x for x in ev.scene_rows if x.role == Role.SCENEADAPT)
    emb = torch.zeros(1, ev.stage0.text_dim)
    if r.probes.caption.strip():
        with torch.inference_mode():
            emb = ev.stage0.encode_text([r.probes.caption]).cpu()
    return [run_probes(row.model, emb, ev.real.entries, ev.scenes, r.probes, ev.common, r.sampling.w_t, s,
                       log=lambda *_: None) for s in seeds]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("-c", "--config", required=True, help="evaluation recipe (its scene.sceneadapt is probed)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--ws", type=float, default=None, help="scene guidance of the probed sampling (default: the recipe's)")
    ap.add_argument("--num", type=int, default=None, help="starts per probe (default: the recipe's probes.num)")
    ap.add_argument("--adapters", default=None, help="Stage 2 adapter file to probe instead of the recipe's scene.sceneadapt")
    ap.add_argument("--caption", default=None, help="the text every probe samples with (\"\": no text; default: the recipe's)")
    args = ap.parse_args()
    torch.set_num_threads(2)
    overrides = {k: v for k, v in (("probes.w_s", args.ws), ("probes.num", args.num), ("scene.sceneadapt", args.adapters),
                                           ("probes.caption", args.caption))
                 if v is not None}
    runs = probe_runs(args.config, args.seeds, overrides)
    cfg = runs[0]["config"]
    print(f"{args.config}: w_s = {cfg['w_s']:g}, {cfg['num']} starts, caption {cfg['caption']!r}, seeds {args.seeds}")
    print("| probe | measure | " + " | ".join(f"seed {s}" for s in args.seeds) + " |")
    print("|---|---|" + ":-:|" * len(args.seeds))
    for probe in ("obstacle", "turned_room", "furniture_only"):
        keys = [k for k, v in runs[0].get(probe, {}).items() if isinstance(v, dict) and "mean" in v]
        for k in keys:
            cells = []
            for run in runs:
                m = run[probe][k]
                cells.append(f"{m['mean']:.3f}" + (f" ± {m['ci']:.3f}" if m.get("ci") else ""))
            print(f"| {probe} | {PROBE_LABELS.get(k, k)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
