"""Where an inbetweening method's error lies between its keyframes (diagnostic; no timing).

Table 3 ranks imputation, MDM + LoRA and CaKey by MJPE over all frames. This splits that error by each
frame's distance, in frames, to its clip's nearest keyframe, for every inbetweening row of an evaluation
recipe, sampled as ``sceneadapt evaluate`` samples them (its rows, batches, seeds, keyframe masks, sampler
and keyframe warp). Per distance bucket, pooled over the valid frames in it:

- **global**: the MJPE of the joints in the scene frame (m), what MJPE(all) averages;
- **pose**: the MJPE of root-relative joints (each frame's pelvis moved to the origin);
- **root**: the pelvis' ground-plane (x, z) distance.

Run it on a recipe whose evaluation set is built from the val split, so nothing is read off the test
entries (``sceneadapt evalset --split val``).

    PYTHONPATH=src .venv/bin/python benchmarks/bench_inbetween_gaps.py -c my_val_recipe.yaml --num 64
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from torch import Tensor

from sceneadapt.datamodules.batch import lengths_to_pad_mask
from sceneadapt.eval.recipe import load_recipe
from sceneadapt.eval.runner import Evaluation

BUCKETS = ((0, 0), (1, 2), (3, 5), (6, 10), (11, 10_000))  # frames to the nearest keyframe, inclusive


def bucket_label(bucket: tuple[int, int]) -> str:
    """A distance bucket as a table heading: ``0``, ``1–2``, ``≥ 11``."""
    lo, hi = bucket
    return f"{lo}" if lo == hi else (f"{lo}–{hi}" if hi < BUCKETS[-1][1] else f"≥ {lo}")


def keyframe_distance(key_mask: Tensor) -> Tensor:
    """``(B, T)`` frames from each frame to its clip's nearest keyframe (``key_mask (B, T)``; a clip with none:
    a large number everywhere).

    >>> keyframe_distance(torch.tensor([[True, False, False, False, True, False]])).tolist()
    [[0, 1, 2, 1, 0, 1]]
    """
    T = key_mask.shape[1]
    t = torch.arange(T)
    far = torch.full(key_mask.shape + (T,), 10 * T)
    gaps = torch.where(key_mask[:, None, :], (t[:, None] - t[None, :]).abs()[None], far)  # (B, T frame, T key)
    return gaps.min(dim=-1).values


def frame_errors(pred: Tensor, gt: Tensor) -> dict[str, Tensor]:
    """Per-frame errors ``(B, T)`` of joints ``(B, T, 22, 3)``: global MJPE, root-relative MJPE, root (x, z)."""
    return {"global": (pred - gt).norm(dim=-1).mean(-1),
            "pose": ((pred - pred[:, :, :1]) - (gt - gt[:, :, :1])).norm(dim=-1).mean(-1),
            "root": (pred[:, :, 0, [0, 2]] - gt[:, :, 0, [0, 2]]).norm(dim=-1)}


def gap_table(recipe: str, num: int, reps: int) -> dict[str, dict[tuple[int, int], dict[str, float]]]:
    """``{row name: {bucket: {"frames", "global", "pose", "root"}}}`` over ``reps`` replications of ``num``
    entries drawn as the evaluation draws them."""
    ev = Evaluation(load_recipe(recipe), log=lambda *_: None).load()
    ev.load_data()
    sums = {row.name: {b: np.zeros(4) for b in BUCKETS} for row in ev.inbetween_rows}
    for rep in range(reps):
        ids, _ = ev.replication_entries(rep, min(num, len(ev.real.entries)))
        for _, chunk, seed in ev.batches(ids, rep):
            batch = ev.inbetween_batch(chunk, seed)
            valid = ~lengths_to_pad_mask(batch["lengths"], batch["key_mask"].shape[1])
            dist = keyframe_distance(batch["key_mask"] & valid)
            with torch.inference_mode():
                gt = ev.stage0.to_joints(batch["keyframes"]).cpu()
                for row in ev.inbetween_rows:
                    err = frame_errors(row.model.to_joints(row.sample(batch)).cpu(), gt)
                    for lo, hi in BUCKETS:
                        m = valid & (dist >= lo) & (dist <= hi)
                        sums[row.name][(lo, hi)] += [float(m.sum())] + [float(err[k][m].sum()) for k in ("global", "pose", "root")]
    return {name: {b: {"frames": s[0], **{k: s[i + 1] / max(s[0], 1.0) for i, k in enumerate(("global", "pose", "root"))}}
                   for b, s in rows.items() if s[0] > 0} for name, rows in sums.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("-c", "--config", required=True, help="evaluation recipe with inbetween rows (build its evaluation set from val)")
    ap.add_argument("--num", type=int, default=64, help="entries per replication")
    ap.add_argument("--reps", type=int, default=1, help="replications (the evaluation's draws of entries and seeds)")
    args = ap.parse_args()
    torch.set_num_threads(2)
    table = gap_table(args.config, args.num, args.reps)
    print(f"{args.config}: {args.reps} x {args.num} entries; MJPE pooled over the frames of each bucket (m)")
    buckets = sorted({b for rows in table.values() for b in rows})
    head = " | ".join(bucket_label(b) for b in buckets)
    for kind in ("global", "pose", "root"):
        print(f"\n{kind}: frames to the nearest keyframe")
        print(f"| row | {head} | all |")
        print("|---|" + ":-:|" * (len(buckets) + 1))
        for name, rows in table.items():
            frames = sum(rows[b]["frames"] for b in buckets if b in rows)
            pooled = sum(rows[b][kind] * rows[b]["frames"] for b in buckets if b in rows) / frames
            cells = " | ".join(f"{rows[b][kind]:.3f}" if b in rows else "—" for b in buckets)
            print(f"| {name} | {cells} | {pooled:.3f} |")
    first = next(iter(table.values()))
    total = sum(v["frames"] for v in first.values())
    print("\nshare of the frames: " + ", ".join(f"{bucket_label(b)}: {v['frames'] / total:.0%}" for b, v in first.items()))


if __name__ == "__main__":
    main()
