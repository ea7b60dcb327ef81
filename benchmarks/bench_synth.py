"""Embedded-world generation speed: seconds and clips/s for ``write_world`` sizes, plus the
per-stage split (clip generation, 263-d features, room voxelisation, path planning).

    .venv/bin/python benchmarks/bench_synth.py [--sizes tiny small full]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from sceneadapt.datamodules.synthetic import SIZES, write_world
from sceneadapt.datamodules.synthetic.actions import FAMILIES
from sceneadapt.datamodules.synthetic.paths import ClearanceMap
from sceneadapt.datamodules.synthetic.rooms import make_room
from sceneadapt.datamodules.synthetic.skeleton_motion import target_bone_lengths
from sceneadapt.datamodules.synthetic.writer_trumans import make_sequence
from sceneadapt.motion import features_from_joints, joints_from_features
from sceneadapt.scene import TRUMANS_LAYOUT, voxelize


def stage_timings() -> list[tuple[str, float, str]]:
    L = target_bone_lengths()
    rows = []
    t0 = time.perf_counter()
    clips = [FAMILIES[f](np.random.default_rng(i), 20, L) for i, f in enumerate(sorted(FAMILIES) * 3)]
    t1 = time.perf_counter()
    rows.append(("clip generation (kinematics)", (t1 - t0) / len(clips) * 1e3, "ms/clip"))
    for c in clips:
        joints_from_features(features_from_joints(c.joints.astype(np.float32)))
    rows.append(("features + recovery", (time.perf_counter() - t1) / len(clips) * 1e3, "ms/clip"))
    room = make_room(np.random.default_rng(0), "bench")
    t2 = time.perf_counter()
    grid = voxelize(room.parts, layout=TRUMANS_LAYOUT)
    rows.append(("voxelize room (300x100x400)", time.perf_counter() - t2, "s/room"))
    t3 = time.perf_counter()
    cmap = ClearanceMap.from_occupancy(grid.occupancy, (grid.origin[0], grid.origin[2]), float(grid.spacing[0]))
    seqs = [make_sequence(np.random.default_rng(k), cmap, L) for k in range(4)]
    frames = sum(len(s) for s in seqs if s is not None)
    rows.append(("plan + animate sequences", frames / (time.perf_counter() - t3), "frames/s (30 fps)"))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", nargs="+", default=["tiny", "small"], choices=list(SIZES))
    args = ap.parse_args()
    print("| stage | value | unit |\n|---|---|---|")
    for name, value, unit in stage_timings():
        print(f"| {name} | {value:.3g} | {unit} |")
    print("\n| size | text clips | rooms x seqs | seconds | text clips/s | ratio to tiny |\n|---|---|---|---|---|---|")
    base = None
    for size in args.sizes:
        n, rooms, seqs = SIZES[size]
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            write_world(d, seed=0, size=size)
            sec = time.perf_counter() - t
        base = base or sec
        print(f"| {size} | {n} | {rooms} x {seqs} | {sec:.1f} | {n / sec:.1f} | {sec / base:.2f} |")


if __name__ == "__main__":
    main()
