"""``sceneadapt import-bvh CLIP.bvh|DIR OUT``: BVH mocap as HumanML3D ``new_joints/`` and ``new_joint_vecs/``
(:mod:`sceneadapt.motion.bvh`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from sceneadapt.errors import InputError
from sceneadapt.io import check_output_dir, save_npy, staged_output
from sceneadapt.motion.bvh import convert_bvh
from sceneadapt.motion.features import features_from_joints, joints_from_features
from sceneadapt.motion.skeleton import FPS, T2M_SKELETON


def arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bvh", type=Path, help="input .bvh file (SMPL-order, Mixamo or CMU skeleton)")
    parser.add_argument("out_dir", type=Path, help="HumanML3D-layout folder: writes new_joints/ and new_joint_vecs/")
    parser.add_argument("--name", default=None, help="clip id for the output files (default: the BVH file's stem)")
    parser.add_argument("--fps", type=float, default=FPS, help="output frame rate (HumanML3D: 20)")
    parser.add_argument("--unit-scale", type=float, default=None, help="metres per BVH unit (default: detect)")
    parser.add_argument("--up", default=None, help="the BVH's up axis: x, y, z, -x, -y, -z (default: detect)")


def main(args: argparse.Namespace) -> int:
    name = args.name or args.bvh.stem
    if not name or "/" in name or "\\" in name or name.startswith("."):
        raise InputError(args.name, "clip name must be a plain file stem")
    pair = [f"new_joint_vecs/{name}.npy", f"new_joints/{name}.npy"]
    check_output_dir(args.out_dir, pair)  # before the work: a file where a folder goes fails now
    joints, info = convert_bvh(args.bvh, args.fps, args.unit_scale, args.up)
    features = features_from_joints(joints, where=args.bvh)
    recovered = joints_from_features(features).numpy()  # as the release's new_joints (T-1 frames)
    with staged_output(args.out_dir, pair) as stage:  # both files of the clip, or neither
        save_npy(stage / pair[0], features)
        save_npy(stage / pair[1], recovered)
    height = float(np.median(recovered[:, T2M_SKELETON.index("head"), 1]))
    print(f"{args.bvh}: {info}; {len(features)} frames, head height {height:.2f} m "
          f"-> {args.out_dir}/new_joint_vecs/{name}.npy, {args.out_dir}/new_joints/{name}.npy")
    return 0
