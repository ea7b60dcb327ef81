"""The embedded world: one call writes ``OUT/humanml3d/`` (text-motion) and ``OUT/trumans/``
(scene-motion) in the real release formats, from a seed (same seed -> byte-identical files)."""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from sceneadapt.errors import InputError

WORLD_VERSION = 2
"""Bumped whenever the generator's output changes for the same seed (2: in-place actions at the scene
sequences' goals), so a world written by an older version is not silently reused (scripts/demo.sh)."""

# size -> (text clips, rooms, sequences per room)
SIZES: dict[str, tuple[int, int, int]] = {
    "tiny": (36, 1, 2),     # tests: a few dozen clips, one room, well under 30 s
    "small": (300, 2, 6),   # <= 2 minutes on 2 CPU cores
    "full": (3000, 8, 24),  # the demo corpus, <= 10 minutes
}


def check_world_args(out_dir: str | Path, seed: int, size: str, overwrite: bool = False) -> Path:
    """Validate before anything is written; every fault is an InputError naming the argument."""
    if size not in SIZES:
        raise InputError("--size", f"unknown size {size!r} (choose from {', '.join(SIZES)})")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise InputError("--seed", f"must be a non-negative integer, got {seed!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder")
    for sub in ("humanml3d", "trumans"):
        if (out / sub).exists() and any((out / sub).iterdir()) and not overwrite:
            raise InputError(out / sub, "already exists and is not empty (pass --overwrite to replace its files)")
    if out.exists() and not os.access(out, os.W_OK):
        raise InputError(out, "folder is not writable")
    return out


def _one_thread() -> None:
    """Worker initialiser: processes, not threads, share the cores (the writers are numpy-bound)."""
    import torch

    torch.set_num_threads(1)


def write_world(out_dir: str | Path, seed: int = 0, size: str = "small", progress: bool = False,
                overwrite: bool = False, workers: int = 1) -> dict:
    """Write the text-motion and scene-motion corpora, in ``workers`` processes (the same bytes
    for any number). Returns their counts and folders: ``{"humanml3d": {...}, "trumans": {...}}``."""
    from sceneadapt.datamodules.synthetic.writer_hml import write_humanml3d
    from sceneadapt.datamodules.synthetic.writer_trumans import write_trumans

    out = check_world_args(out_dir, seed, size, overwrite)
    if not isinstance(workers, int) or workers < 1:
        raise InputError("--workers", f"must be a positive integer, got {workers!r}")
    n_clips, n_rooms, n_seq = SIZES[size]
    if workers == 1:
        return {
            "humanml3d": write_humanml3d(out / "humanml3d", n_clips, seed, progress=progress),
            "trumans": write_trumans(out / "trumans", n_rooms, n_seq, seed, progress=progress),
        }
    # spawn, not fork: the parent may hold torch's OpenMP pool, which a forked child can deadlock on
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_one_thread) as pool:
        scenes = pool.submit(write_trumans, out / "trumans", n_rooms, n_seq, seed, False)  # first: the longest task
        text = write_humanml3d(out / "humanml3d", n_clips, seed, progress=progress, pool=pool)
        return {"humanml3d": text, "trumans": scenes.result()}
