"""Where a Stage 1 model's keyframe error comes from: x̂0 at the keyframes against the noise level.

For validation clips of a HumanML3D-format corpus (deterministic crops; never the evaluation entries),
keyframes every ``--stride`` frames (seeded random phase, first and last frames set), per adapter file:

- **given q_sample'd clips** (the training distribution): the keyframe error of x̂0 at each timestep
  t, split into the root's ground-plane (x, z) error, the global MJPE and the root-relative MJPE (m),
  next to the root (x, z) error of copying the input (``x_t / √ᾱ_t``) and the EDM ``c_out(t)``;
- **along a sampling run** (DDIM, ``--steps``): the same errors of each step's x̂0, and of the step's
  input ``x_t / √ᾱ_t``: how far the sampler's keyframe rows are from where training put them;
- **where the layers act**: how much the CaKey layers change the activation they modulate,
  ``‖CaKey(a) − a‖ / ‖a‖`` per row, averaged over the layers, at keyframe rows and at the other motion rows
  (0 there for sparse CaKey by construction; what a dense one, ``sparse=False``, learnt to do off the keyframes).

    PYTHONPATH=src .venv/bin/python benchmarks/bench_cakey_keyframes.py \
        --base runs/demo/stage0/checkpoints/last.ckpt --adapters runs/demo/stage1_cakey/checkpoints/adapters-last.safetensors
"""

from __future__ import annotations

import argparse

import torch
from torch import Tensor

from sceneadapt.datamodules import HumanML3DDataModule
from sceneadapt.datamodules.batch import sample_keyframe_mask
from sceneadapt.stages import Inbetweening
from sceneadapt.stages.common import Conditions
from sceneadapt.diffusion.samplers import SamplingOptions


def val_batch(model: Inbetweening, root: str, num: int) -> dict:
    dm = HumanML3DDataModule(root, batch_size=num, text_encoder=model.text_encoder_name, abs_root=model.abs_root,
                             max_motion_length=model.max_frames, num_workers=0)
    dm.setup("fit")
    return next(iter(dm.val_dataloader()))


def key_errors(model: Inbetweening, x0: Tensor, x0_hat: Tensor, key: Tensor) -> dict[str, float]:
    """Keyframe errors (m) of ``x0_hat (B, T, 263)`` against ``x0`` at ``key (B, T)``: root (x, z)
    distance, global MJPE, root-relative MJPE."""
    j, j_hat = model.to_joints(x0)[key], model.to_joints(x0_hat)[key]  # (N, 22, 3)
    root = (j_hat[:, 0, [0, 2]] - j[:, 0, [0, 2]]).norm(dim=-1).mean()
    glob = (j_hat - j).norm(dim=-1).mean()
    local = ((j_hat - j_hat[:, :1]) - (j - j[:, :1])).norm(dim=-1).mean()
    return {"root_xz": float(root), "global": float(glob), "local": float(local)}


@torch.inference_mode()
def over_t(model: Inbetweening, batch: dict, key: Tensor, ts: list[int]) -> list[dict]:
    x0, pad = batch["motion"], batch["pad_mask"]
    noise = torch.randn(x0.shape, generator=torch.Generator().manual_seed(0))
    rows = []
    for ti in ts:
        t = torch.full((x0.shape[0],), ti, dtype=torch.long)
        x_t = model.schedule.q_sample(x0, t, noise)
        x0_hat = model.denoise(x_t, t, x0, key, pad)
        a = float(model.schedule.sqrt_alphas_cumprod[ti])
        c_out = float(model.parameterisation.coefficient("c_out", t[:1], 1)) if model.parameterisation.kind == "edm" else 1.0
        rows.append({"t": ti, "c_out": c_out, **key_errors(model, x0, x0_hat, key),
                     "copy_root_xz": key_errors(model, x0, x_t / a, key)["root_xz"]})
    return rows


@torch.inference_mode()
def along_run(model: Inbetweening, batch: dict, key: Tensor, steps: int) -> list[dict]:
    """Each DDIM step's x̂0 and input at the keyframes (the denoiser wrapped to record them)."""
    x0, lengths = batch["motion"], batch["lengths"]
    rows: list[dict] = []
    denoise = model.denoise

    def recording(x_t: Tensor, t: Tensor, keyframes: Tensor, key_mask: Tensor, pad_mask) -> Tensor:
        out = denoise(x_t, t, keyframes, key_mask, pad_mask)
        ti = int(t[0])
        a = float(model.schedule.sqrt_alphas_cumprod[ti])
        rows.append({"t": ti, **key_errors(model, x0, out, key), "input_root_xz": key_errors(model, x0, x_t / a, key)["root_xz"]})
        return out

    model.denoise = recording  # instance attribute: Inbetweening.denoiser's model_fn calls self.denoise
    try:
        x = model.sample(Conditions(keyframes=x0, key_mask=key), lengths, SamplingOptions(steps=steps, sampler="ddim", seed=0, progress=False))
    finally:
        del model.denoise
    rows.append({"t": "final", **key_errors(model, x0, x, key), "input_root_xz": float("nan")})
    return rows


@torch.inference_mode()
def layer_change(model: Inbetweening, batch: dict, key: Tensor, ts: list[int]) -> list[dict]:
    """Per timestep: the mean over CaKey layers of ``‖out − in‖ / ‖in‖`` at the keyframe rows and at the other
    valid motion rows of q_sample'd clips (forward hooks on the layers, which the injected backbone calls as modules)."""
    from sceneadapt.adapters import CaKeyAdapter

    x0, pad = batch["motion"], batch["pad_mask"]
    noise = torch.randn(x0.shape, generator=torch.Generator().manual_seed(0))
    other = ~key & ~pad
    sums: dict[str, list[float]] = {}

    def record(layer, inputs, out):
        h, _, layout = inputs
        P = layout.prefix_tokens
        rel = (out[:, P:] - h[:, P:]).norm(dim=-1) / h[:, P:].norm(dim=-1).clamp(min=1e-12)  # (B, T)
        sums["key"].append(float(rel[key].mean()))
        sums["other"].append(float(rel[other].mean()))

    layers = [m for m in model.modules() if isinstance(m, CaKeyAdapter)]
    hooks = [m.register_forward_hook(record) for m in layers]
    rows = []
    try:
        for ti in ts:
            sums.update(key=[], other=[])
            t = torch.full((x0.shape[0],), ti, dtype=torch.long)
            model.denoise(model.schedule.q_sample(x0, t, noise), t, x0, key, pad)
            rows.append({"t": ti, "layers": len(layers), "key": sum(sums["key"]) / len(sums["key"]),
                         "other": sum(sums["other"]) / len(sums["other"])})
    finally:
        for h in hooks:
            h.remove()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="Stage 0 checkpoint")
    ap.add_argument("--adapters", nargs="+", required=True, help="Stage 1 adapter files")
    ap.add_argument("--data", default="data/world/humanml3d")
    ap.add_argument("--num", type=int, default=32)
    ap.add_argument("--stride", type=int, default=20)
    ap.add_argument("--steps", type=int, default=10, help="DDIM steps of the sampling run (the evaluation's: 10)")
    ap.add_argument("--ts", type=int, nargs="+", default=[0, 2, 5, 10, 15, 20, 25, 30, 35, 40, 45, 49])
    args = ap.parse_args()
    for path in args.adapters:
        model = Inbetweening.from_adapter_file(args.base, path)
        batch = val_batch(model, args.data, args.num)
        key = sample_keyframe_mask(batch["lengths"], batch["motion"].shape[1], args.stride,
                                   generator=torch.Generator().manual_seed(1)) & ~batch["pad_mask"]
        print(f"\n{path}: {int(key.sum())} keyframes in {key.shape[0]} clips")
        print("| t | c_out | x̂0 root (x,z) m | x̂0 MJPE global m | x̂0 MJPE root-rel. m | copy x_t/√ᾱ root (x,z) m |")
        print("|---|---|---|---|---|---|")
        for r in over_t(model, batch, key, args.ts):
            print(f"| {r['t']} | {r['c_out']:.3f} | {r['root_xz']:.3f} | {r['global']:.3f} | {r['local']:.3f} | {r['copy_root_xz']:.3f} |")
        print(f"\nalong DDIM {args.steps} steps (seed 0):")
        print("| step t | x̂0 root (x,z) m | x̂0 MJPE global m | x̂0 MJPE root-rel. m | input x_t/√ᾱ root (x,z) m |")
        print("|---|---|---|---|---|")
        for r in along_run(model, batch, key, args.steps):
            print(f"| {r['t']} | {r['root_xz']:.3f} | {r['global']:.3f} | {r['local']:.3f} | {r['input_root_xz']:.3f} |")
        print("\nwhere the CaKey layers act: ‖CaKey(a) − a‖ / ‖a‖ per row, mean over the layers (q_sample'd clips)")
        print("| t | keyframe rows | other motion rows |")
        print("|---|---|---|")
        for r in layer_change(model, batch, key, args.ts):
            print(f"| {r['t']} | {r['key']:.4f} | {r['other']:.4f} |")


if __name__ == "__main__":
    main()
