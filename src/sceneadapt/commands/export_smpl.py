"""``sceneadapt export-smpl JOINTS --body-model SMPL.npz --out DIR``: fit an SMPL body to saved joints
(:mod:`sceneadapt.export.smpl`) and write one OBJ mesh a frame.
"""

from __future__ import annotations

import argparse

from sceneadapt.export.smpl import NUM_FITTED, BodyModel, fit_smpl, write_smpl_sequence


def arguments(p: argparse.ArgumentParser) -> None:
    p.epilog = "example: sceneadapt export-smpl out/sample00_joints.npy --body-model models/SMPL_NEUTRAL.npz --out out/body00/"
    p.add_argument("joints", help="joints .npy (T, 22, 3), e.g. a generate sample's <stem>_joints.npy")
    p.add_argument("--body-model", required=True, help="SMPL / SMPL-X body model in its .npz form (never a .pkl)")
    p.add_argument("--out", required=True, help="output folder: frameNNNN.obj + smpl_params.npz")
    p.add_argument("--steps", type=int, default=200, help="optimisation steps (all frames at once)")
    p.add_argument("--fit-betas", action="store_true", help="also fit one body shape for the clip")


def main(args: argparse.Namespace) -> int:
    from sceneadapt.io import load_npy

    joints = load_npy(args.joints, shape=(None, NUM_FITTED, 3), finite=True, dtype_kind="f")
    body = BodyModel.from_npz(args.body_model)
    fit = fit_smpl(joints, body, steps=args.steps, fit_betas=args.fit_betas, progress=True)
    paths = write_smpl_sequence(args.out, body, fit)
    err = fit["joint_error"]
    print(f"wrote {len(paths)} meshes to {args.out} (joint fit error: mean {float(err.mean()) * 100:.2f} cm, "
          f"max {float(err.max()) * 100:.2f} cm)")
    return 0
