"""``sceneadapt evaluate -c RECIPE --out DIR``: every method of an evaluation recipe over its evaluation set,
sharded over processes and resumable (:func:`sceneadapt.eval.evaluate.run`), and the report.
"""

from __future__ import annotations

import argparse
import sys

import yaml

from sceneadapt.diffusion.samplers import SAMPLERS
from sceneadapt.errors import InputError
from sceneadapt.diffusion.schedule import SPACINGS
from sceneadapt.eval.evaluate import run
from sceneadapt.eval.launch import STRATEGIES
from sceneadapt.motion.warp import KEYFRAME_WARPS
from sceneadapt.precision import add_precision_argument


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-c", "--config", required=True, help="evaluation recipe (YAML), e.g. recipes/eval/demo.yaml")
    p.add_argument("--out", help="output folder (default: the recipe's out)")
    p.add_argument("--replications", type=int, help="override protocol.replications")
    p.add_argument("--num-samples", type=int, help="override protocol.num_samples (>= 32, R-precision batches)")
    p.add_argument("--steps", type=int, help="override sampling.steps")
    p.add_argument("--sampler", choices=SAMPLERS, help="override sampling.sampler (ddim | ddpm | dpm++2m)")
    p.add_argument("--spacing", choices=SPACINGS, help="override sampling.spacing (uniform | quadratic | logsnr | karras)")
    p.add_argument("--guidance-interval", type=float, nargs=2, metavar=("SIGMA_LO", "SIGMA_HI"),
                   help="override sampling.guidance_interval: guide only where sigma is in (lo, hi]")
    p.add_argument("--keyframe-warp", choices=KEYFRAME_WARPS,
                   help="override sampling.keyframe_warp (none | root | all): warp x0 through the keyframes of every row that has them")
    add_precision_argument(p)
    p.add_argument("--device", default="cpu", help="torch device for generation (cpu, cuda, cuda:N with one device)")
    p.add_argument("--devices", type=int, default=1,
                   help="processes per node: CPU processes, or GPUs with --device cuda (docs/scale.md)")
    p.add_argument("--num-nodes", type=int, default=1, help="nodes, under srun / torchrun --nnodes (docs/scale.md)")
    p.add_argument("--strategy", choices=STRATEGIES, default="auto", help="Lightning strategy (auto: ddp when several processes)")
    p.add_argument("--fresh", action="store_true",
                   help="discard the shard records of an earlier, unfinished run in the output folder instead of resuming")
    p.add_argument("--plan", action="store_true",
                   help="print the samples per row and the estimated time here and on N devices (a short calibration), run nothing")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="settings",
                   help="override any recipe key, the value read as YAML (repeatable), e.g. --set dno.enabled=true "
                        "--set dno.iterations=300")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _overrides(args: argparse.Namespace) -> dict:
    overrides = {}
    for key, value in (("protocol.replications", args.replications), ("protocol.num_samples", args.num_samples),
                       ("sampling.steps", args.steps), ("sampling.sampler", args.sampler),
                       ("sampling.spacing", args.spacing), ("sampling.guidance_interval", args.guidance_interval),
                       ("sampling.keyframe_warp", args.keyframe_warp),
                       ("sampling.precision", args.precision)):
        if value is not None:
            overrides[key] = value
    for setting in getattr(args, "settings", []):
        key, sep, text = setting.partition("=")
        if not sep or not key.strip():
            raise InputError("--set", f"expected KEY=VALUE (a dotted recipe key), got {setting!r}")
        try:
            overrides[key.strip()] = yaml.safe_load(text)
        except yaml.YAMLError:
            raise InputError("--set", f"{key.strip()}: the value {text!r} is not YAML") from None
    return overrides


def _leave_process_group() -> None:
    """Close the run's process group, if it has one, so that no process leaves it with a warning of its own."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def main(args: argparse.Namespace) -> int:
    from sceneadapt.eval.launch import PeerFailed, spawned_by_lightning
    from sceneadapt.eval.report import main_table

    log = (lambda s: None) if args.quiet else (lambda s: print(f"sceneadapt evaluate: {s}", file=sys.stderr))
    if args.plan:
        from sceneadapt.eval.plan import plan_main

        return plan_main(args.config, out=args.out, overrides=_overrides(args), device=args.device, devices=args.devices,
                         num_nodes=args.num_nodes, log=log)
    try:
        results, paths = run(args.config, out=args.out, overrides=_overrides(args), device=args.device, devices=args.devices,
                             num_nodes=args.num_nodes, strategy=args.strategy, fresh=args.fresh, relaunchable=True, log=log)
    except PeerFailed as e:  # rank 0 reports it; a process Lightning started beside it leaves quietly
        return 0 if spawned_by_lightning() else e.code
    finally:
        _leave_process_group()
    if results is None:  # not rank 0: rank 0 prints the tables
        return 0
    print(main_table(results))
    for c in results["claims"]:
        print(f"[{c['status']}] {c['claim']}")
    print(f"report: {paths['html']} (also {paths['markdown'].name}, results.json)")
    return 0
