"""``sceneadapt import-mdm WEIGHTS --out stage0.ckpt``: MDM's released weights as a Stage 0 checkpoint
(:func:`sceneadapt.stages.import_mdm.import_mdm`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sceneadapt.stages.import_mdm import import_mdm
from sceneadapt.text.factory import MDM_CLIP


def arguments(p: argparse.ArgumentParser) -> None:
    p.epilog = ("example: sceneadapt import-mdm save/humanml_trans_enc_512/model000475000.pt "
                "--clip models/clip-vit-base-patch32 --stats data/HumanML3D --out stage0_mdm.ckpt")
    p.add_argument("weights", help="MDM's model*.pt (a state dict; an args.json beside it is read)")
    p.add_argument("--stats", required=True, help="folder holding HumanML3D's Mean.npy and Std.npy")
    p.add_argument("--clip", default=None, help="local CLIP ViT-B/32 folder (transformers layout); "
                   f"left out, the checkpoint names {MDM_CLIP!r} and --text-encoder supplies it at load time")
    p.add_argument("--out", required=True, help="the Stage 0 checkpoint to write")
    p.add_argument("--num-heads", type=int, default=4, help="attention heads (not stored in the tensors)")
    p.add_argument("--diffusion-steps", type=int, default=None, help="override args.json (MDM: 1000; 50-step model: 50)")
    p.add_argument("--mask-frames", action=argparse.BooleanOptionalAction, default=None,
                   help="override args.json: padded frames masked in attention (MDM's 50-step model)")


def main(args: argparse.Namespace) -> int:
    out = import_mdm(args.weights, args.out, stats=args.stats, clip=args.clip, num_heads=args.num_heads,
                     diffusion_steps=args.diffusion_steps, mask_frames=args.mask_frames)
    print(f"wrote {out} (TextToMotion, relative root, text encoder "
          f"{'clip:' + str(Path(args.clip).resolve()) if args.clip else MDM_CLIP})")
    return 0
