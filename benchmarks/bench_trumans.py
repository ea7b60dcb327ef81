"""TrumansDataModule throughput: cold preprocessing, warm (cached) setup, and batches through the loader.

    python benchmarks/bench_trumans.py [--size tiny|small] [--seed 0] [--batch 32] [--repeats 3]

Writes the embedded world's TRUMANS corpus (``write_world``) into a temporary folder, then times, in one
process:

- ``features_from_joints`` alone on every clip's 197 joint frames: the baseline, the irreducible part
  of preprocessing;
- the scenes' SDF grids (``SDFGrid.from_occupancy`` on the 300×100×400 occupancy), a one-off per scene,
  cached on disk afterwards;
- cold preprocessing (SDF grids already cached): resample, cut, features, abs root, local grids, write
  the ``.npz`` cache;
- warm setup: a new DataModule that only loads the cache;
- one epoch through the train DataLoader (normalise + collate into the batch contract).

Columns: clips, seconds (fastest of ``--repeats`` runs; the machine is shared), clips/s, and the ratio
of each row's clips/s to the cold row's.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from sceneadapt.datamodules.trumans import TrumansDataModule, clip_offsets
from sceneadapt.datamodules.trumans_release import TrumansRelease
from sceneadapt.motion import features_from_joints


def baseline_features(release: TrumansRelease, step: int = 2, clip_frames: int = 196) -> tuple[int, float]:
    """features_from_joints on every clip (no cutting/grids/cache): (clips, seconds)."""
    jobs = []
    for seq in release.sequences():
        frames = np.arange(seq.start, seq.stop, step)
        for off in clip_offsets(len(frames), clip_frames, clip_frames):
            raw = frames[off : off + clip_frames + 1]
            jobs.append(release.body_joints(int(raw[0]), int(raw[-1]) + 1, step))
    t0 = time.perf_counter()
    for j in jobs:
        features_from_joints(j)
    return len(jobs), time.perf_counter() - t0


def best_of(fn, repeats: int):
    """(fastest seconds, last result) over ``repeats`` runs: the least-disturbed run on a shared box."""
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="small", choices=["tiny", "small"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    from sceneadapt.datamodules.synthetic.world import write_world

    tmp = Path(tempfile.mkdtemp(prefix="bench_trumans_"))
    try:
        t0 = time.perf_counter()
        write_world(tmp, seed=args.seed, size=args.size)
        t_write = time.perf_counter() - t0
        root = tmp / "trumans"
        release = TrumansRelease.open(root)
        n_base, t_base = min((baseline_features(release) for _ in range(args.repeats)), key=lambda r: r[1])

        t0 = time.perf_counter()
        for name in release.scene_list:
            release.sdf(name)  # builds and caches each scene's SDF grid
        t_sdf = time.perf_counter() - t0

        kw = dict(batch_size=args.batch, val_fraction=0.0, test_fraction=0.0)

        def cold_setup() -> TrumansDataModule:
            m = TrumansDataModule(str(root), **kw)
            if m.cache_path().exists():
                m.cache_path().unlink()
            m.setup()
            assert not m.loaded_from_cache
            return m

        def warm_setup() -> TrumansDataModule:
            m = TrumansDataModule(str(root), **kw)
            m.setup()
            assert m.loaded_from_cache
            return m

        t_cold, cold = best_of(cold_setup, args.repeats)
        n = cold.stats["clips"]
        t_warm, warm = best_of(warm_setup, args.repeats)
        loader = warm.train_dataloader()
        t_epoch, seen = best_of(lambda: sum(b["motion"].shape[0] for b in loader), args.repeats)

        rows = [
            ("features_from_joints only (baseline)", n_base, t_base),
            ("cold preprocess (SDF cached)", n, t_cold),
            ("warm setup (npz cache)", n, t_warm),
            (f"train loader epoch (B={args.batch})", seen, t_epoch),
        ]
        cold_rate = n / t_cold
        print(f"TRUMANS layout from write_world(size={args.size!r}): {len(release)} frames at 30 fps, "
              f"{len(release.sequences())} sequences, {len(release.scene_list)} scenes; {cold.stats}")
        print(f"(world written in {t_write:.1f} s; SDF grids {t_sdf:.1f} s for {len(release.scene_list)} scenes, "
              f"{t_sdf / len(release.scene_list):.1f} s each, once: cached on disk)")
        print()
        print(f"| {'stage':<38} | {'clips':>6} | {'seconds':>8} | {'clips/s':>9} | {'x cold':>7} |")
        print(f"|{'-' * 40}|{'-' * 8}|{'-' * 10}|{'-' * 11}|{'-' * 9}|")
        for label, count, secs in rows:
            rate = count / secs if secs > 0 else float("inf")
            print(f"| {label:<38} | {count:>6} | {secs:>8.3f} | {rate:>9.1f} | {rate / cold_rate:>7.2f} |")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
