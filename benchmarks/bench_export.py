"""Export of one 196-frame clip to every format (goal: each under a second on this machine).

    python benchmarks/bench_export.py [--frames 196] [--repeats 3] [--no-scene]

Prints, per format, the fastest of ``--repeats`` runs (wall and this process's CPU time: the box
is shared, and ffmpeg runs in a child process, so its CPU is not in the CPU column), the output
size, and the ratio to the goal. Baselines run in the same process on the same frames: plain
imageio writers (GIF through imageio's Pillow colour quantisation of RGB frames, MP4 through
imageio's v2 FFMPEG writer with default settings) and a bare ``np.save`` of the joints.
The scene is a TRUMANS-layout (300, 100, 400) occupancy grid with two boxes (footprint per call).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from sceneadapt.export import ViewerSample, to_bvh, to_glb, to_video, write_viewer
from sceneadapt.export.video import render_frames
from sceneadapt.scene import TRUMANS_LAYOUT, OccupancyGrid

SAMPLE = Path(os.environ.get("SCENEADAPT_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
GOAL_S = 1.0


def clip(frames: int) -> np.ndarray:
    """The released HumanML3D clip 012314 (170 frames), continued back and forth to ``frames``."""
    j = np.load(SAMPLE / "humanml3d_sample" / "new_joints" / "012314.npy").astype(np.float64)
    reps = -(-frames // (2 * len(j)))
    return np.concatenate([j, j[::-1]] * reps)[:frames]


def room() -> OccupancyGrid:
    occ = np.zeros(TRUMANS_LAYOUT.shape, dtype=bool)
    occ[100:150, 0:40, 100:250] = True  # a table-height block
    occ[200:220, 0:90, 50:90] = True  # a cupboard
    return OccupancyGrid.from_layout(occ, TRUMANS_LAYOUT)


def timed(fn, repeats: int) -> tuple[float, float]:
    fn()  # warm-up: imports, caches
    wall, cpu = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w)
        cpu.append(time.process_time() - c)
    return min(wall), min(cpu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=196)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-scene", action="store_true", help="videos and GLB without the scene")
    args = ap.parse_args()
    joints = clip(args.frames)
    noisy = joints + np.random.default_rng(0).normal(0, 0.005, joints.shape)  # non-rigid, like generated motion
    scene = None if args.no_scene else room()
    tmp = Path(tempfile.mkdtemp(prefix="bench_export_"))
    import imageio.v2 as iio2
    import imageio.v3 as iio

    def old_gif() -> None:  # baseline: RGB frames quantised by Pillow inside imageio
        frames = render_frames(joints, scene=scene)
        iio.imwrite(tmp / "old.gif", np.stack(frames), extension=".gif", duration=50.0, loop=0)

    def old_mp4() -> None:  # baseline: imageio v2 FFMPEG writer, default preset
        frames = render_frames(joints, scene=scene)
        with iio2.get_writer(tmp / "old.mp4", format="FFMPEG", mode="I", fps=20, codec="libx264",
                             macro_block_size=16, pixelformat="yuv420p") as w:
            for f in frames:
                w.append_data(f)

    cases = [
        ("npy (np.save, baseline)", lambda: np.save(tmp / "j.npy", joints.astype(np.float32)), tmp / "j.npy"),
        ("bvh (rigid clip: rotations only)", lambda: to_bvh(joints, tmp / "a.bvh"), tmp / "a.bvh"),
        ("bvh (non-rigid: + per-joint positions)", lambda: to_bvh(noisy, tmp / "b.bvh"), tmp / "b.bvh"),
        ("glb" + ("" if scene is None else " + scene mesh"), lambda: to_glb(joints, tmp / "a.glb", scene=scene), tmp / "a.glb"),
        ("mp4" + ("" if scene is None else " + footprint"), lambda: to_video(joints, tmp / "a.mp4", scene=scene), tmp / "a.mp4"),
        ("mp4, plain imageio writer (baseline)", old_mp4, tmp / "old.mp4"),
        ("gif" + ("" if scene is None else " + footprint"), lambda: to_video(joints, tmp / "a.gif", scene=scene), tmp / "a.gif"),
        ("gif, plain imageio writer (baseline)", old_gif, tmp / "old.gif"),
        ("html viewer" + ("" if scene is None else " + footprint"),
         lambda: write_viewer(tmp / "v.html", [ViewerSample("clip", joints, scene, np.zeros(joints.shape[:2], bool))]), tmp / "v.html"),
    ]
    print(f"export of a {args.frames}-frame clip, fastest of {args.repeats} (goal < {GOAL_S:g} s each)")
    print(f"{'format':<42} {'wall s':>7} {'cpu s':>7} {'size kB':>8} {'wall/goal':>9}")
    for name, fn, out in cases:
        wall, cpu = timed(fn, args.repeats)
        print(f"{name:<42} {wall:7.3f} {cpu:7.3f} {out.stat().st_size / 1024:8.0f} {wall / GOAL_S:9.2f}")
    for p in tmp.iterdir():
        p.unlink()
    tmp.rmdir()


if __name__ == "__main__":
    main()
