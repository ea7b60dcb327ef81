"""HumanML3DDataModule: cold index time and warm clips/s to the collate on a synthetic corpus.

Writes a HumanML3D-layout directory of ``--clips`` random clips (29,228 = the release's all.txt)
into a temp dir, lengths drawn from ``--frames`` (short clips keep the disk use down; 1 % are
under 40 frames to exercise the skip path), three generated captions each, a train/val split.
Then, in one process:

- cold: a DataModule with an empty cache indexes both splits (header scan, text parse, full
  validation and packing), then the abs-root statistics and the caption table;
- warm: a new DataModule over the same cache opens everything again;
- throughput: training batches of 64 from the DataLoader (crop, abs-root, normalise, pad,
  collate), num_workers 0, against a baseline that reads each sample's own ``.npy`` per item.

Goals: cold index <= 30 s, >= 5,000 clips/s to the collate. Captions go through the
``hash`` encoder; the MiniLM row times the one-off caption encoding the cache then saves.

    .venv/bin/python benchmarks/bench_datamodule.py [--clips 29228] [--batches 60]
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from sceneadapt.datamodules.batch import MotionCollate
from sceneadapt.datamodules.humanml3d import HumanML3DDataModule
from sceneadapt.motion import FEATURE_DIM, Normalizer

VERBS = ["walks", "runs", "jumps", "turns", "waves", "squats", "kicks", "bows", "jogs", "spins"]
HOW = ["slowly", "quickly", "forward", "backward", "in a circle", "to the left", "to the right", "twice"]


def write_corpus(root: Path, clips: int, frames: tuple[int, int], seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    (root / "new_joint_vecs").mkdir(parents=True)
    (root / "texts").mkdir()
    names = [f"{'M' if i % 2 else ''}{i:06d}" for i in range(clips)]
    mean, std = np.zeros(FEATURE_DIM, np.float32), np.ones(FEATURE_DIM, np.float32)
    np.save(root / "Mean.npy", mean)
    np.save(root / "Std.npy", std)
    base = rng.standard_normal((frames[1], FEATURE_DIM)).astype(np.float32) * 0.1
    for i, name in enumerate(names):
        n = int(rng.integers(20, 39)) if i % 100 == 99 else int(rng.integers(frames[0], frames[1]))
        np.save(root / "new_joint_vecs" / f"{name}.npy", base[:n] + np.float32(i * 1e-4))
        lines = []
        for _ in range(3):
            v, h = VERBS[rng.integers(len(VERBS))], HOW[rng.integers(len(HOW))]
            lines.append(f"a person {v} {h} {i % 97}#a/DET person/NOUN {v[:-1]}/VERB#0.0#0.0")
        (root / "texts" / f"{name}.txt").write_text("\n".join(lines) + "\n")
    cut = int(0.9 * clips)
    (root / "train.txt").write_text("\n".join(names[:cut]) + "\n")
    (root / "val.txt").write_text("\n".join(names[cut:]) + "\n")


class Clock:
    """Wall and process-CPU seconds (the machine is shared: CPU time is the steadier number)."""

    def __enter__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.wall, time.process_time() - self.cpu


def naive_rate(root: Path, names: list[str], norm: Normalizer, n: int, batch: int = 64) -> Clock:
    """Baseline: one ``np.load`` per item from its own file, same crop/normalise/pad/collate."""
    collate, rng = MotionCollate(196), np.random.default_rng(0)
    emb = torch.zeros(384)
    clock = Clock().__enter__()
    for _ in range(0, n, batch):
        items = []
        for name in rng.choice(names, batch):
            clip = np.load(root / "new_joint_vecs" / f"{name}.npy")
            m = min(len(clip), 196) // 4 * 4
            o = int(rng.integers(len(clip) - m + 1))
            items.append({"motion": torch.from_numpy(norm.normalize(clip[o : o + m])), "text_emb": emb})
        collate(items)
    clock.__exit__()
    clock.n = n
    return clock


def loader_rate(dm: HumanML3DDataModule, batches: int) -> Clock:
    loader = dm.train_dataloader()
    it = iter(loader)
    next(it)  # worker start-up and first batch are not throughput
    with Clock() as clock:
        clock.n = 0
        for _ in range(batches):
            try:
                batch = next(it)
            except StopIteration:  # a small corpus: start the next epoch
                it = iter(loader)
                batch = next(it)
            clock.n += len(batch["name"])
    return clock


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clips", type=int, default=29228)
    ap.add_argument("--frames", type=int, nargs=2, default=(40, 80), help="clip length range [lo, hi)")
    ap.add_argument("--batches", type=int, default=60)
    ap.add_argument("--keep", help="write the corpus here and keep it (default: a temp dir)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    work = Path(args.keep or tempfile.mkdtemp(prefix="bench_hml_"))
    root, cache = work / "HumanML3D", work / "cache"
    rows: list[tuple[str, str, str, str]] = []

    def seconds(name: str, c: Clock) -> None:
        rows.append((name, f"{c.wall:.2f} s", f"{c.cpu:.2f} s", ""))

    def rate(name: str, c: Clock, base: Clock | None) -> None:
        ratio = "1.00x" if base is None else f"{(c.n / c.cpu) / (base.n / base.cpu):.2f}x"
        rows.append((name, f"{c.n / c.wall:.0f}/s", f"{c.n / c.cpu:.0f}/s", ratio))

    try:
        with Clock() as c:
            write_corpus(root, args.clips, tuple(args.frames))
        seconds("write synthetic corpus (not a goal)", c)
        kw = dict(batch_size=64, text_encoder="hash", cache_dir=str(cache), cache_text=False)

        with Clock() as c:
            cold = HumanML3DDataModule(str(root), abs_root=True, **kw)
            train, val = cold.index("train"), cold.index("val")
        seconds(f"cold index, train + val ({args.clips} ids, {len(train) + len(val)} samples)", c)
        with Clock() as c:
            cold.normalizer  # noqa: B018  abs-root statistics over the training clips
        seconds("cold abs-root statistics", c)
        with Clock() as c:
            cold.dataset("train")
        seconds("caption table (hash encoder, no cache)", c)
        with Clock() as c:
            warm = HumanML3DDataModule(str(root), abs_root=True, **kw)
            warm.index("train"), warm.index("val"), warm.normalizer  # noqa: B018
        seconds("warm index (train + val) + statistics", c)
        warm.dataset("train")

        base = naive_rate(root, list(map(str, train.clip_names)), warm.normalizer, args.batches * 64)
        rate("baseline: np.load per item, relative", base, None)
        rel = HumanML3DDataModule(str(root), abs_root=False, **kw)
        rate("DataLoader, relative root, 0 workers", loader_rate(rel, args.batches), base)
        rate("DataLoader, abs root, 0 workers", loader_rate(warm, args.batches), base)
        two = loader_rate(HumanML3DDataModule(str(root), abs_root=True, num_workers=2, **kw), args.batches)
        rows.append(("DataLoader, abs root, 2 workers", f"{two.n / two.wall:.0f}/s", "(workers)", ""))

        try:
            from sceneadapt.text import MiniLMEncoder

            enc = MiniLMEncoder()
            caps = [str(x) for x in np.unique(train.captions)[:512]]
            with Clock() as c:
                enc.encode(caps)
            c.n = len(caps)
            name = "MiniLM caption encoding, once (captions)"
            rows.append((name, f"{c.n / c.wall:.0f}/s", f"{c.n / c.cpu:.0f}/s", ""))
        except Exception as e:  # the optional package may be absent
            rows.append((f"MiniLM skipped ({type(e).__name__})", "", "", ""))
    finally:
        if not args.keep:
            with Clock() as c:
                shutil.rmtree(work, ignore_errors=True)
            seconds("delete the corpus and caches (not a goal)", c)

    print(f"\nHumanML3DDataModule, {args.clips} clips of {args.frames[0]}-{args.frames[1]} frames, "
          f"torch {torch.__version__}, {os.cpu_count()} CPUs (shared)\n")
    print(f"| {'measure':<52} | {'wall':>10} | {'CPU':>10} | {'vs base':>7} |")
    print(f"|{'-' * 54}|{'-' * 12}|{'-' * 12}|{'-' * 9}|")
    for name, wall, cpu, ratio in rows:
        print(f"| {name:<52} | {wall:>10} | {cpu:>10} | {ratio:>7} |")

if __name__ == "__main__":
    main()
