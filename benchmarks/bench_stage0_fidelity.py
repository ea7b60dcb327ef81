"""How faithfully a Stage 0 denoiser treats (nearly) clean input: what CaKey's keyframes inherit.

For validation clips of a HumanML3D-format corpus (deterministic crops), per checkpoint:

- given the *clean* clip at t = 0, the x̂0 error: masked MSE of the normalised features (a converged
  x0-predictor returns its input) and the mean joint-position error in metres;
- at low noise, the normalised root z channel (the forward axis of the global-root features) of x̂0
  against x0: least-squares slope, mean bias and RMSE, next to the RMSE of copying the input
  (``x_t / √ᾱ_t``). A bias > 0 moves the root forward at every late sampling step.

    .venv/bin/python benchmarks/bench_stage0_fidelity.py RUN/checkpoints/last.ckpt [...] --data data/world/humanml3d
"""

from __future__ import annotations

import argparse

import torch

from sceneadapt.datamodules import HumanML3DDataModule
from sceneadapt.diffusion import masked_l2
from sceneadapt.stages import TextToMotion, load_stage

ROOT_Z = 2  # abs-root features: channels 0-2 are the root angle, x and z (sceneadapt.motion.to_abs_root)


def val_batch(model: TextToMotion, root: str, num: int) -> dict:
    dm = HumanML3DDataModule(root, batch_size=num, text_encoder=model.text_encoder_name, abs_root=model.abs_root,
                             max_motion_length=model.max_frames, num_workers=0)
    dm.setup("fit")
    return next(iter(dm.val_dataloader()))


@torch.inference_mode()
def fidelity(model: TextToMotion, batch: dict, fractions=(0.0, 0.1, 0.3, 0.6)) -> dict:
    x0, pad, emb = batch["motion"], batch["pad_mask"], batch["text_emb"]
    valid = ~pad
    B = x0.shape[0]
    mp = model.backbone_pad_mask(pad)
    t0 = torch.zeros(B, dtype=torch.long)
    x0_hat = model.predict_x0(x0, t0, emb, pad_mask=mp)  # the clean clip itself as input at t = 0
    j, j_hat = model.to_joints(x0), model.to_joints(x0_hat)
    joint_err = ((j - j_hat).norm(dim=-1).mean(-1) * valid).sum() / valid.sum()
    out = {"clean_mse": float(masked_l2(x0, x0_hat, valid)), "clean_joint_m": float(joint_err), "root": []}
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(x0.shape, generator=g)
    T = model.schedule.num_timesteps
    for f in fractions:
        ti = min(T - 1, round(f * T))
        t = torch.full((B,), ti, dtype=torch.long)
        x_t = model.schedule.q_sample(x0, t, noise)
        pred = model.predict_x0(x_t, t, emb, pad_mask=mp)
        a = float(model.schedule.sqrt_alphas_cumprod[ti])
        y, x, copy = pred[..., ROOT_Z][valid], x0[..., ROOT_Z][valid], (x_t[..., ROOT_Z] / a)[valid]
        xc = x - x.mean()
        slope = float((xc * (y - y.mean())).sum() / xc.square().sum())
        out["root"].append({"t": ti, "slope": slope, "bias": float((y - x).mean()),
                            "rmse": float((y - x).square().mean().sqrt()), "copy_rmse": float((copy - x).square().mean().sqrt())})
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("ckpts", nargs="+")
    ap.add_argument("--data", required=True, help="HumanML3D-format root (the world's humanml3d/)")
    ap.add_argument("--num", type=int, default=64, help="validation clips")
    args = ap.parse_args()
    rows = []
    for path in args.ckpts:
        model = load_stage(path, TextToMotion)
        rows.append((path, model.parameterisation.kind, fidelity(model, val_batch(model, args.data, args.num))))
    print(f"{args.num} validation clips of {args.data}")
    print("| checkpoint | parameterisation | clean t=0: feature MSE | joints (m) | root z at t: slope / bias / RMSE (copy RMSE) |")
    print("|---|---|---|---|---|")
    for path, kind, r in rows:
        root = "; ".join(f"t={e['t']}: {e['slope']:.3f} / {e['bias']:+.3f} / {e['rmse']:.3f} ({e['copy_rmse']:.3f})" for e in r["root"])
        print(f"| {path} | {kind} | {r['clean_mse']:.4f} | {r['clean_joint_m']:.3f} | {root} |")


if __name__ == "__main__":
    main()
