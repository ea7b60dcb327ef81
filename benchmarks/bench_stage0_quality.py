"""Stage 0 quality an observer would check: per action family, the fraction of generated clips that
show the family's signature (:mod:`sceneadapt.eval.families`), for a trained checkpoint.

    .venv/bin/python benchmarks/bench_stage0_quality.py runs/demo/stage0/checkpoints/last.ckpt [--num 8]

The clips are sampled at the checkpoint's recipe settings (its ``sampling.w_t`` and
``sampling.guidance_interval``); ``--guide-every-step`` guides every step instead.
"""

from __future__ import annotations

import argparse
import time

from sceneadapt.eval.families import PROMPTS, judge_model
from sceneadapt.stages import TextToMotion, load_stage


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("ckpt")
    ap.add_argument("--num", type=int, default=8)
    ap.add_argument("--steps", type=int, default=25)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--guide-every-step", action="store_true",
                    help="text guidance at every step instead of the recipe's sampling.guidance_interval")
    args = ap.parse_args()
    model = load_stage(args.ckpt, TextToMotion)
    t = time.perf_counter()
    interval = None if args.guide_every_step else model.guidance_interval
    rates = judge_model(model, n=args.num, seconds=args.seconds, steps=args.steps, guidance_interval=interval)
    dt = time.perf_counter() - t
    print(f"{args.ckpt}: {args.num} samples per family, {args.steps} DDIM steps, w_t={model.guidance}, "
          f"guidance interval {interval}, {dt:.1f} s")
    print("| family | prompt | judged right |")
    print("|---|---|---|")
    for fam, r in rates.items():
        print(f"| {fam} | {PROMPTS[fam]} | {r:.2f} |")
    print(f"families right in at least half the samples: {sum(r >= 0.5 for r in rates.values())} of {len(rates)}")


if __name__ == "__main__":
    main()
