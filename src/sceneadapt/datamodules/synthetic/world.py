"""The embedded world: one call writes ``OUT/humanml3d/`` (text-motion) and ``OUT/trumans/``
(scene-motion) in the real release formats, from a seed (same seed -> byte-identical files)."""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from sceneadapt.errors import InputError

WORLD_VERSION = 6
"""Bumped whenever the generator's output changes for the same seed, so a world written by an older
version is not silently reused (scripts/demo.sh). 2: in-place actions at the scene sequences' goals.
3: many varied rooms (off-centre and L-shaped, free-standing furniture, every piece placed), walks whose
straight line is blocked and walks that end facing furniture, and ``trumans/room_layout.json``; the
release files keep their format, so older worlds still load. 4: ``trumans/{train,val,test}_rooms.txt``,
the held-out rooms. 5: deeper, wider shelves and cabinets along the walls and solid kitchen islands among the
free-standing pieces, so that furniture, not only the walls, meets the motion started at the evaluation poses.
6: ``trumans/actions.json``, the walks and actions placed in each scene sequence (the other files unchanged)."""

# size -> (text clips, rooms, sequences per room); ``--rooms`` / ``--seqs-per-room`` override the last two
SIZES: dict[str, tuple[int, int, int]] = {
    "tiny": (36, 1, 3),     # tests: a few dozen clips, one room (3 sequences: enough goals to act at), < 30 s
    "small": (300, 4, 3),   # <= 2 minutes on 2 CPU cores
    "full": (3000, 64, 5),  # the demo corpus, <= 5 minutes with 2 workers
}
MAX_ROOMS = 999  # room names are room_000 ... room_999
# val and test shares of the rooms a world of AUTO_MIN_ROOMS or more rooms lists in trumans/{split}_rooms.txt:
# the DataModule's and the evaluation set's split_by "auto" read them, so every consumer holds out the same rooms
ROOM_FRACTIONS = (0.1, 0.1)


def _positive(option: str, value, most: int | None = None) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1 or (most is not None and value > most):
        bound = f" no larger than {most}" if most is not None else ""
        raise InputError(option, f"must be a positive integer{bound}, got {value!r}")
    return value


def check_world_args(out_dir: str | Path, seed: int, size: str, overwrite: bool = False,
                     rooms: int | None = None, seqs_per_room: int | None = None) -> Path:
    """Validate before anything is written; every fault is an InputError naming the argument."""
    if size not in SIZES:
        raise InputError("--size", f"unknown size {size!r} (choose from {', '.join(SIZES)})")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise InputError("--seed", f"must be a non-negative integer, got {seed!r}")
    if rooms is not None:
        _positive("--rooms", rooms, MAX_ROOMS)
    if seqs_per_room is not None:
        _positive("--seqs-per-room", seqs_per_room)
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


def check_rooms(n_rooms: int, seed: int) -> None:
    """Draw every room's layout (cheap: no voxels), so that a room that cannot hold its furniture is an
    InputError before anything is written. The writer draws the same rooms again from the same streams."""
    import numpy as np

    from sceneadapt.datamodules.synthetic.rooms import make_room

    for r in range(n_rooms):
        make_room(np.random.default_rng([seed, 2, r]), f"room_{r:03d}")


def write_world(out_dir: str | Path, seed: int = 0, size: str = "small", progress: bool = False,
                overwrite: bool = False, workers: int = 1, rooms: int | None = None,
                seqs_per_room: int | None = None) -> dict:
    """Write the text-motion and scene-motion corpora, in ``workers`` processes (the same bytes
    for any number); ``rooms`` and ``seqs_per_room`` override the size's. Returns their counts and
    folders: ``{"humanml3d": {...}, "trumans": {...}}``."""
    from sceneadapt.datamodules.synthetic.writer_hml import write_humanml3d
    from sceneadapt.datamodules.synthetic.writer_trumans import write_trumans

    out = check_world_args(out_dir, seed, size, overwrite, rooms, seqs_per_room)
    if not isinstance(workers, int) or workers < 1:
        raise InputError("--workers", f"must be a positive integer, got {workers!r}")
    n_clips, n_rooms, n_seq = SIZES[size]
    n_rooms, n_seq = rooms or n_rooms, seqs_per_room or n_seq
    check_rooms(n_rooms, seed)
    if workers == 1:
        text = write_humanml3d(out / "humanml3d", n_clips, seed, progress=progress)
        scenes = write_trumans(out / "trumans", n_rooms, n_seq, seed, progress=progress)
    else:
        # spawn, not fork: the parent may hold torch's OpenMP pool, which a forked child can deadlock on
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_one_thread) as pool:
            text = write_humanml3d(out / "humanml3d", n_clips, seed, progress=progress, pool=pool)
            scenes = write_trumans(out / "trumans", n_rooms, n_seq, seed, progress=progress, pool=pool)
    scenes["room_split"] = write_room_split(out / "trumans")
    return {"humanml3d": text, "trumans": scenes}


def write_room_split(trumans: Path) -> dict[str, int]:
    """``trumans/{train,val,test}_rooms.txt`` (:data:`ROOM_FRACTIONS` of the rooms held out, by the rooms'
    name hash: :func:`~sceneadapt.datamodules.trumans_split.room_hash_split`) for a world of
    ``AUTO_MIN_ROOMS`` or more rooms; a smaller world lists none (split by sequence) and loses stale lists."""
    import numpy as np

    from sceneadapt.datamodules.trumans_split import AUTO_MIN_ROOMS, SPLITS, room_file, room_hash_split, write_room_files

    rooms = [str(r) for r in np.load(trumans / "scene_list.npy", allow_pickle=False)]
    if len(rooms) < AUTO_MIN_ROOMS:
        for split in SPLITS:
            (trumans / room_file(split)).unlink(missing_ok=True)
        return {}
    return write_room_files(trumans, room_hash_split(rooms, *ROOM_FRACTIONS))
