"""How large each dual-CFG term is along a text + scene sampling run (diagnostic; no timing).

For the first ``--num`` entries of an evaluation recipe's evaluation set (use a recipe whose evaluation
set is built from val, never the test entries), SceneAdapt samples with the recipe's sampler at
``w_t`` (the recipe's) and ``--ws``; at every step this records the RMS, over valid frames and
normalised feature channels, of the text term ``D(T,∅) − D(∅,∅)`` and of the scene term
``D(∅,S) − D(∅,∅)`` (paper, "Sampling"), split into the four root channels and the other 259. The terms
are read where the guided denoiser evaluates them (``GuidedDenoiser._evaluate``), so the run is the
evaluation's own sampling, batches and seeds included.

    PYTHONPATH=src .venv/bin/python benchmarks/bench_guidance_terms.py -c my_val_recipe.yaml --ws 1
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from sceneadapt.diffusion import guidance as G
from sceneadapt.eval.recipe import load_recipe
from sceneadapt.eval.rows import Role
from sceneadapt.eval.runner import Evaluation
from sceneadapt.motion.warp import ROOT_CHANNELS


def term_rms(recipe: str, w_s: float, num: int) -> dict[int, np.ndarray]:
    """``{t: mean over batches of (text, scene, text root, scene root, text rest, scene rest) RMS}``."""
    ev = Evaluation(load_recipe(recipe, {"w_s": [w_s]}), log=lambda *_: None).load()
    ev.load_data()
    row = next(r for r in ev.scene_rows if r.role == Role.SCENEADAPT)
    seen: dict[int, list[list[float]]] = {}
    evaluate = G.GuidedDenoiser._evaluate

    def recording(self, x_t, t, cond, K):
        out = evaluate(self, x_t, t, cond, K)
        if K == 3:  # (∅,∅), (T,∅), (∅,S), stacked in that order (SceneAware.denoiser)
            B = x_t.shape[0]
            null, text, scene = out[:B], out[B:2 * B], out[2 * B:]
            pad = cond.get("pad_mask")
            valid = torch.ones(B, x_t.shape[1]) if pad is None else (~pad[:B]).float()
            valid = valid[..., None]

            def rms(d):
                return float(((d**2 * valid).sum() / (valid.sum() * d.shape[-1])).sqrt())

            dt, ds = text - null, scene - null
            pose = slice(ROOT_CHANNELS.stop, None)
            seen.setdefault(int(t[0]), []).append([rms(dt), rms(ds), rms(dt[..., ROOT_CHANNELS]), rms(ds[..., ROOT_CHANNELS]),
                                                   rms(dt[..., pose]), rms(ds[..., pose])])
        return out

    G.GuidedDenoiser._evaluate = recording
    try:
        for _, chunk, seed in ev.batches(np.arange(min(num, len(ev.real.entries))), 0):
            with torch.inference_mode():
                row.sample(ev.scene_batch(chunk, seed, row.model))
    finally:
        G.GuidedDenoiser._evaluate = evaluate
    return {t: np.mean(v, axis=0) for t, v in seen.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("-c", "--config", required=True, help="evaluation recipe (its scene.sceneadapt is measured)")
    ap.add_argument("--ws", type=float, default=1.0, help="scene guidance weight of the run")
    ap.add_argument("--num", type=int, default=64, help="entries (from the start of the evaluation set)")
    args = ap.parse_args()
    torch.set_num_threads(2)
    table = term_rms(args.config, args.ws, args.num)
    print(f"{args.config}: w_s = {args.ws:g}, {args.num} entries")
    print("| t | text term RMS | scene term RMS | scene / text | root (4 channels): text / scene | other 259: text / scene |")
    print("|---|:-:|:-:|:-:|:-:|:-:|")
    for t in sorted(table, reverse=True):
        m = table[t]
        print(f"| {t} | {m[0]:.3f} | {m[1]:.3f} | {m[1] / m[0]:.2f} | {m[2]:.3f} / {m[3]:.3f} | {m[4]:.3f} / {m[5]:.3f} |")


if __name__ == "__main__":
    main()
