"""Does the local grid fit the Stage 2 data? Extents that hold the training clips, and what the grids hold.

    .venv/bin/python benchmarks/bench_grid_extent.py [--world data/world] [--window 196]
        [--extent XLO XHI YLO YHI ZLO ZHI] [--coverage 0.95 0.99] [--patch 6 4]

For the Stage 2 training clips (the TRUMANS DataModule's train split, as benchmarks/bench_world.py reads
it; canonical frame, docs/scene.md "Frames and units") and the local grid ``--extent`` (default
:data:`sceneadapt.scene.DEFAULT_EXTENT`, 24³ cells), prints:

1. the per-axis extent that holds ``--coverage`` of the frames, by their pelvis or by all 22 joints (y
   starts at the floor, 0), fitted by :func:`sceneadapt.scene.local.fit_extent`, with the share of frames
   whose pelvis (or all 22 joints) the fitted box and the current grid hold on all three axes at once;
2. per grid layer (y): its height and the share of occupied cells over every grid; the layers empty in
   every grid;
3. the cells: occupied, of them wall/solid (a column occupied on every layer up to the top of the
   highest layer any grid occupies: walls, pillars and the solid beyond the scene's faces) and furniture
   (every other occupied cell; a heuristic: a shelf as tall as the wall counts as solid);
4. per patch size: the share of patches entirely solid and entirely empty (paper: 6 -> 64 patches).

No training and no timing: every number is counted from the DataModule's own clips and grids.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch

from sceneadapt.datamodules import TrumansDataModule
from sceneadapt.motion import joints_from_features
from sceneadapt.scene import LocalGridSpec
from sceneadapt.scene.local import fit_extent


def training_clips(world: Path, window: int, spec: LocalGridSpec, cache: str) -> tuple[torch.Tensor, np.ndarray]:
    """``(N, T, 22, 3)`` canonical joints and ``(N, X, Y, Z)`` bool grids of the train split's clips."""
    dm = TrumansDataModule(str(world / "trumans"), clip_frames=window, max_frames=window, cache_dir=cache,
                           grid_extent=spec.flat_extent())
    ds = dm.dataset("train")
    if len(ds) == 0:
        raise SystemExit(f"{world}: the train split has no {window}-frame clips")
    joints = torch.stack([joints_from_features(dm.normalizer.denormalize(ds[i]["motion"]), abs_root=True)
                          for i in range(len(ds))])
    grids = np.stack([ds[i]["scene"][0].numpy() > 0.5 for i in range(len(ds))])
    return joints.double(), grids


def fmt(lo_hi: tuple[float, float]) -> str:
    return f"[{lo_hi[0]:.2f}, {lo_hi[1]:.2f}]"


def extent_table(joints: torch.Tensor, spec: LocalGridSpec, coverages: list[float]) -> None:
    pelvis = joints[:, :, 0].reshape(-1, 3)
    frames = joints.reshape(-1, joints.shape[2], 3)  # (N·T, 22, 3)
    print("| points | coverage per axis | x (m) | y (m) | z (m) | pelvis frames inside (all axes) | "
          "frames with all joints inside |")
    print("|---|---|---|---|---|---|---|")
    for name, pts in (("pelvis", pelvis), ("all 22 joints of a frame", frames)):
        for c in coverages:
            ext = fit_extent(pts, c, lo=(None, 0.0, None))
            box = LocalGridSpec(spec.shape, ext, spec.rule)
            print(f"| {name} | {c:.2f} | {fmt(ext[0])} | {fmt(ext[1])} | {fmt(ext[2])} | "
                  f"{box.covers(pelvis).double().mean():.3f} | {box.covers(frames).all(-1).double().mean():.3f} |")
    print(f"| current grid | – | {fmt(spec.extent[0])} | {fmt(spec.extent[1])} | {fmt(spec.extent[2])} | "
          f"{spec.covers(pelvis).double().mean():.3f} | {spec.covers(frames).all(-1).double().mean():.3f} |")


def layer_table(grids: np.ndarray, spec: LocalGridSpec) -> int:
    """Prints the per-layer table; returns the number of layers from the floor to the highest occupied one."""
    (ylo, yhi), ny = spec.extent[1], spec.shape[1]
    dy = (yhi - ylo) / ny
    per_layer = grids.mean(axis=(0, 1, 3))  # (Y,)
    empty = [j for j in range(ny) if not grids[:, :, j].any()]
    print("| layer | y (m) | occupied share | empty in every grid |")
    print("|---|---|---|---|")
    for j in range(ny):
        print(f"| {j} | {ylo + j * dy:.2f}-{ylo + (j + 1) * dy:.2f} | {per_layer[j]:.3f} | {'yes' if j in empty else ''} |")
    occupied = [j for j in range(ny) if j not in empty]
    top = max(occupied) + 1 if occupied else 0
    print(f"\nlayers empty in every grid: {len(empty)} of {ny} ({len(empty) / ny:.1%})"
          + (f"; everything above {ylo + top * dy:.2f} m is empty" if top < ny else ""))
    return top


def cell_table(grids: np.ndarray, top: int) -> None:
    occ = grids.mean()
    solid_cols = grids[:, :, :top].all(axis=2) if top else np.zeros_like(grids[:, :, 0])  # (N, X, Z)
    wall = (grids[:, :, :top] & solid_cols[:, :, None]).sum() / grids.size
    furniture = occ - wall
    print("| cells | share of all cells | share of the cells below the top occupied layer |")
    print("|---|---|---|")
    below = grids[:, :, :top].size or 1
    for name, share in (("occupied", occ), ("wall/solid (full-height columns)", wall), ("furniture (the rest)", furniture)):
        print(f"| {name} | {share:.3f} | {share * grids.size / below:.3f} |")


def patch_table(grids: np.ndarray, sizes: list[int]) -> None:
    print("| patch (cells) | patches per grid | entirely solid | entirely empty | mixed |")
    print("|---|---|---|---|---|")
    N, X, Y, Z = grids.shape
    for p in sizes:
        if X % p or Y % p or Z % p:
            print(f"| {p} | – (does not divide {X}x{Y}x{Z}) | | | |")
            continue
        blocks = grids.reshape(N, X // p, p, Y // p, p, Z // p, p)
        full, none = blocks.all(axis=(2, 4, 6)), ~blocks.any(axis=(2, 4, 6))
        print(f"| {p} | {full[0].size} | {full.mean():.3f} | {none.mean():.3f} | {1 - full.mean() - none.mean():.3f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="data/world")
    ap.add_argument("--window", type=int, default=196, help="clip frames (the Stage 2 recipes' 196)")
    ap.add_argument("--extent", type=float, nargs=6, default=None, help="xlo xhi ylo yhi zlo zhi (default: the default grid)")
    ap.add_argument("--coverage", type=float, nargs="+", default=[0.95, 0.99])
    ap.add_argument("--patch", type=int, nargs="+", default=[6, 4])
    args = ap.parse_args()
    world, spec = Path(args.world), LocalGridSpec.from_flat_extent(args.extent)
    with tempfile.TemporaryDirectory() as tmp:
        joints, grids = training_clips(world, args.window, spec, tmp)
    print(f"{world}: {joints.shape[0]} Stage 2 training clips of {args.window} frames; local grid {spec.to_dict()}\n")
    extent_table(joints, spec, args.coverage)
    print()
    top = layer_table(grids, spec)
    print()
    cell_table(grids, top)
    print()
    patch_table(grids, args.patch)


if __name__ == "__main__":
    main()
