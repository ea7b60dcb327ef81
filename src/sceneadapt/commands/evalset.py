"""``sceneadapt evalset --world DIR --out evalset.json``: the text–scene–start-pose evaluation set
(:mod:`sceneadapt.eval.evalset`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sceneadapt.datamodules.trumans_split import SPLIT_BY
from sceneadapt.errors import InputError
from sceneadapt.eval.evalset import MIN_ROOT_HEIGHT, TOP_FRACTION, build_evalset, write_evalset


def arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--world", required=True, help="folder holding humanml3d/ and trumans/ (the layouts of the releases)")
    parser.add_argument("--out", required=True, help="output JSON file")
    parser.add_argument("--num", type=int, default=None, help="number of entries (default: every eligible caption)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the caption and start-pose draws")
    parser.add_argument("--split", default="test", help="HumanML3D split whose captions are used")
    parser.add_argument("--humanml3d", default=None, help="HumanML3D folder (default: WORLD/humanml3d)")
    parser.add_argument("--trumans", default=None, help="TRUMANS folder (default: WORLD/trumans)")
    parser.add_argument("--frame-stride", type=int, default=1, help="use every n-th TRUMANS frame")
    parser.add_argument("--min-root-height", type=float, default=MIN_ROOT_HEIGHT,
                        help=f"drop frames whose pelvis is lower (sitting/lying), m (default {MIN_ROOT_HEIGHT})")
    parser.add_argument("--top-fraction", type=float, default=TOP_FRACTION,
                        help=f"keep this fraction of frames with the most clearance (default {TOP_FRACTION})")
    parser.add_argument("--joints-file", default="human_joints.npy", help="TRUMANS joints array inside the world's trumans/ folder")
    parser.add_argument("--split-by", choices=SPLIT_BY, default="auto",
                        help="the Stage 2 data's split rule: start poses from the rooms of --split under a room split "
                             "(auto: the world's room lists, else by room from 10 rooms on)")
    parser.add_argument("--val-fraction", type=float, default=0.05, help="the Stage 2 data's val_fraction")
    parser.add_argument("--test-fraction", type=float, default=0.05, help="the Stage 2 data's test_fraction")


def main(args: argparse.Namespace) -> int:
    world = Path(args.world)
    if not world.is_dir():
        raise InputError(world, "world folder not found")
    evalset = build_evalset(
        args.humanml3d or world / "humanml3d", args.trumans or world / "trumans",
        num=args.num, seed=args.seed, split=args.split, frame_stride=args.frame_stride,
        min_root_height=args.min_root_height, top_fraction=args.top_fraction, joints_file=args.joints_file,
        split_by=args.split_by, val_fraction=args.val_fraction, test_fraction=args.test_fraction,
    )
    write_evalset(args.out, evalset)
    s = evalset["summary"]
    if args.num is not None and s["entries"] < args.num:
        print(f"note: only {s['entries']} eligible captions in the {args.split} split (asked for {args.num})")
    print(f"wrote {s['entries']} entries to {args.out} ({s['kept_frames']} start frames of {s['standing_frames']} "
          f"standing, clearance {s['clearance_min_m']:.2f}-{s['clearance_max_m']:.2f} m; "
          f"{s['excluded_terrain_captions']} terrain captions excluded; " + (
              f"start poses in the {len(s['split']['rooms'])} {args.split} rooms {', '.join(s['split']['rooms'])})"
              if s["split"]["by"] == "room" else "sequence split: start poses in every room)"))
    return 0
