"""``sceneadapt synth OUT_DIR --seed N --size tiny|small|full [--rooms N] [--seqs-per-room K]``: write the
embedded world."""

from __future__ import annotations

import argparse
import json
import os

from sceneadapt.datamodules.synthetic.world import SIZES, check_world_args, write_world
from sceneadapt.errors import InputError


def default_workers() -> int:
    return max(1, min(8, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1))


def arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out_dir", help="output folder; receives humanml3d/ and trumans/")
    parser.add_argument("--seed", type=str, default="0", help="non-negative integer seed (default 0)")
    parser.add_argument("--size", default="small", help=f"one of {', '.join(SIZES)} (default small)")
    parser.add_argument("--overwrite", action="store_true", help="replace files of an existing world")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--rooms", type=str, default=None,
                        help="rooms of the scene-motion corpus (default: the size's; " +
                             ", ".join(f"{k} {v[1]}" for k, v in SIZES.items()) + ")")
    parser.add_argument("--seqs-per-room", type=str, default=None,
                        help="sequences per room (default: the size's; " +
                             ", ".join(f"{k} {v[2]}" for k, v in SIZES.items()) + ")")
    parser.add_argument("--workers", type=str, default=str(default_workers()),
                        help=f"processes that write it (default {default_workers()}: the CPU's cores, at most 8; "
                             "the files are the same for any number)")


def main(args: argparse.Namespace) -> int:
    try:
        seed = int(args.seed)
    except ValueError:
        raise InputError("--seed", f"must be a non-negative integer, got {args.seed!r}") from None
    try:
        workers = int(args.workers)
    except ValueError:
        raise InputError("--workers", f"must be a positive integer, got {args.workers!r}") from None
    counts = {}
    for option, value in (("--rooms", args.rooms), ("--seqs-per-room", args.seqs_per_room)):
        try:
            counts[option] = None if value is None else int(value)
        except ValueError:
            raise InputError(option, f"must be a positive integer, got {value!r}") from None
    rooms, seqs = counts["--rooms"], counts["--seqs-per-room"]
    check_world_args(args.out_dir, seed, args.size, args.overwrite, rooms, seqs)
    summary = write_world(args.out_dir, seed=seed, size=args.size, progress=not args.no_progress,
                          overwrite=args.overwrite, workers=workers, rooms=rooms, seqs_per_room=seqs)
    print(json.dumps(summary, indent=1, default=float))
    return 0
