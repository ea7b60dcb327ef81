"""Throughput of the motion representation: features_from_joints and joints_from_features.

    python benchmarks/bench_motion.py [--batch 64] [--frames 196] [--repeats 5]

Prints frames/s. The baseline for recovery is the generic-quaternion formulation of the
reference ``recover_from_ric`` (build (cos, 0, sin, 0) quaternions, expand them over the joints,
rotate with a general quaternion-vector product), written here and run in the same process.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sceneadapt.motion import features_from_joints, joints_from_features

SAMPLE = Path(os.environ.get("SCENEADAPT_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def qrot_generic(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    u, w = q[..., 1:], q[..., :1]
    uv = torch.cross(u, v, dim=-1)
    return v + 2 * (w * uv + torch.cross(u, uv, dim=-1))


def recover_baseline(data: torch.Tensor) -> torch.Tensor:
    """(..., T, 263) -> (..., T, 22, 3) with general quaternion algebra (reference-style)."""
    ang = torch.cumsum(torch.nn.functional.pad(data[..., :-1, 0], (1, 0)), dim=-1)
    q = torch.zeros(data.shape[:-1] + (4,), dtype=data.dtype, device=data.device)
    q[..., 0], q[..., 2] = torch.cos(ang), torch.sin(ang)
    qinv = q * torch.tensor([1.0, -1, -1, -1], dtype=data.dtype, device=data.device)
    vel = torch.zeros(data.shape[:-1] + (3,), dtype=data.dtype, device=data.device)
    vel[..., 1:, 0], vel[..., 1:, 2] = data[..., :-1, 1], data[..., :-1, 2]
    root = torch.cumsum(qrot_generic(qinv, vel), dim=-2)
    root[..., 1] = data[..., 3]
    ric = data[..., 4:67].unflatten(-1, (21, 3))
    body = qrot_generic(qinv[..., None, :].expand(ric.shape[:-1] + (4,)), ric)
    body = body + root[..., None, :] * torch.tensor([1.0, 0, 1], dtype=data.dtype, device=data.device)
    return torch.cat([root[..., None, :], body], dim=-2)


def timed(fn, repeats: int, sync=lambda: None) -> float:
    for _ in range(3):  # warm-up (allocator, kernels, caches)
        fn()
    sync()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    return min(times)  # the least-disturbed run: this box is shared (timeit does the same)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--frames", type=int, default=196)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: on a loaded machine more only add contention; 0: torch's choice)")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    B, T = args.batch, args.frames

    joints_path = SAMPLE / "humanml3d_sample" / "new_joints" / "012314.npy"
    feats_path = SAMPLE / "humanml3d_sample" / "new_joint_vecs" / "012314.npy"
    if not joints_path.is_file():
        print(f"sample data not found under {SAMPLE} (set SCENEADAPT_SHARED_DATA)", file=sys.stderr)
        return 2
    joints = np.load(joints_path)
    clip = np.concatenate([joints, joints[::-1]])[: T + 1]  # T+1 frames -> T feature frames
    feats = np.load(feats_path)
    feats = np.concatenate([feats, feats])[:T]
    batch = torch.from_numpy(np.stack([np.roll(feats, k, axis=0) for k in range(B)]))

    rows: list[tuple[str, str, float, float | None]] = []
    t = timed(lambda: features_from_joints(clip), args.repeats)
    rows.append(("features_from_joints", f"({T + 1}, 22, 3) numpy", T / t, None))

    t_single = timed(lambda: joints_from_features(feats), args.repeats)
    rows.append(("joints_from_features", f"({T}, 263) numpy", T / t_single, None))

    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    for dev in devices:
        x = batch.to(dev)
        sync = torch.cuda.synchronize if dev == "cuda" else (lambda: None)
        t_base = timed(lambda: recover_baseline(x), args.repeats, sync)
        t_ours = timed(lambda: joints_from_features(x), args.repeats, sync)
        torch.testing.assert_close(joints_from_features(x), recover_baseline(x), atol=1e-5, rtol=0)
        rows.append((f"recover_baseline [{dev}]", f"({B}, {T}, 263) fwd", B * T / t_base, 1.0))
        rows.append((f"joints_from_features [{dev}]", f"({B}, {T}, 263) fwd", B * T / t_ours, t_base / t_ours))
        xg = x.clone().requires_grad_(True)

        def fwd_bwd(fn):
            return lambda: fn(xg).square().sum().backward()

        t_base = timed(fwd_bwd(recover_baseline), args.repeats, sync)
        t_ours = timed(fwd_bwd(joints_from_features), args.repeats, sync)
        rows.append((f"recover_baseline [{dev}]", f"({B}, {T}, 263) fwd+bwd", B * T / t_base, 1.0))
        rows.append((f"joints_from_features [{dev}]", f"({B}, {T}, 263) fwd+bwd", B * T / t_ours, t_base / t_ours))

    print(f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads"
          + (f", {torch.cuda.get_device_name()}" if torch.cuda.is_available() else ""))
    print(f"| {'function':<30} | {'input':<22} | {'frames/s':>12} | {'vs baseline':>11} |")
    print(f"|{'-' * 32}|{'-' * 24}|{'-' * 14}|{'-' * 13}|")
    for name, shape, fps, ratio in rows:
        r = "" if ratio is None else f"{ratio:.2f}x"
        print(f"| {name:<30} | {shape:<22} | {fps:>12,.0f} | {r:>11} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
