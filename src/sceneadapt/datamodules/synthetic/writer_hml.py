"""Write the procedural text-motion corpus in the HumanML3D release layout (docs/facts.md §1.5):

    humanml3d/new_joints/<id>.npy       (T-1, 22, 3) float32, recovered from the features (as released)
    humanml3d/new_joint_vecs/<id>.npy   (T-1, 263) float32, features_from_joints of the 20 fps clip
    humanml3d/texts/<id>.txt            3-4 lines ``caption#word/POS ...#0.0#0.0``
    humanml3d/{train,val,test,train_val,all}.txt, Mean.npy, Std.npy (group-averaged std)
    humanml3d/clips.csv                 id,family,locomotion,frames (for tests, benchmarks, evalsets)

Every clip draws from its own generator seeded by (seed, clip index), so the corpus is
byte-identical for a seed and does not depend on the order it is written in, nor on how many
processes write it.
"""

from __future__ import annotations

import re
from concurrent.futures import Executor
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from sceneadapt.datamodules.synthetic.actions import FAMILIES
from sceneadapt.datamodules.synthetic.captions import captions_for, text_line
from sceneadapt.datamodules.synthetic.kit import Clip
from sceneadapt.datamodules.synthetic.skeleton_motion import target_bone_lengths
from sceneadapt.io import atomic_write, save_npy

FPS = 20
MIN_FRAMES, MAX_FRAMES = 40, 196  # feature frames kept by the HumanML3D loaders (40 <= len < 200, max 196)
SPLITS = (("train", 0.80), ("val", 0.05), ("test", 0.15))

# Heavier weight on the motions that would run into furniture if placed in a room (long walks,
# runs, circles): Stage 2 has to learn to bend exactly these around obstacles.
FAMILY_WEIGHTS = {"walk": 4.0, "run": 2.5, "jog": 2.0, "circle": 2.5, "walk_turn": 2.0, "zigzag": 1.5,
                  "walk_stop": 1.5, "stop_and_go": 1.5, "walk_backwards": 1.2}


def remove_stale(root: Path, folders: dict[str, str], keep: set[str], pattern: str) -> None:
    """After an ``--overwrite`` run, delete this writer's own files (names matching ``pattern``)
    that the new world no longer has, so a smaller world over a larger one is exactly the new one."""
    for folder, suffix in folders.items():
        for p in sorted((root / folder).glob(f"*{suffix}")):
            if re.fullmatch(pattern, p.stem) and p.stem not in keep:
                p.unlink()


def family_schedule(n: int, seed: int) -> list[str]:
    """Which family each of ``n`` clips is (weighted, every family present once n >= #families)."""
    names = sorted(FAMILIES)
    w = np.array([FAMILY_WEIGHTS.get(k, 1.0) for k in names])
    rng = np.random.default_rng([seed, 7])
    first = list(rng.permutation(names))[:n]
    rest = rng.choice(names, size=max(0, n - len(first)), p=w / w.sum())
    return first + [str(x) for x in rest]


def generate_clip(family: str, seed: int, index: int, lengths: np.ndarray) -> tuple[Clip, list[str]]:
    """One clip of ``family`` at 20 fps with 41..197 joint frames, and its captions. Redraws (from
    the clip's own stream) when an action's repetitions would not fit the length window."""
    rng = np.random.default_rng([seed, 1, index])
    for _ in range(20):
        clip = FAMILIES[family](rng, FPS, lengths)
        if MIN_FRAMES + 1 <= len(clip.joints) <= MAX_FRAMES + 1:
            return clip, captions_for(family, clip.slots, rng)
    raise RuntimeError(f"family {family!r} produced no clip within {MIN_FRAMES + 1}..{MAX_FRAMES + 1} frames")




def write_clips(root: str | Path, items: list[tuple[int, str]], seed: int) -> list[str]:
    """Write clips ``(index, family)`` under ``root``; returns their ``clips.csv`` rows. Each clip
    depends only on (seed, index), so any split of the clips across processes writes the same bytes."""
    from sceneadapt.motion import features_from_joints, joints_from_features

    root, lengths, rows = Path(root), target_bone_lengths(), []
    for i, family in items:
        clip, captions = generate_clip(family, seed, i, lengths)
        clip_id = f"{i:06d}"
        feats = features_from_joints(clip.joints.astype(np.float32), where=f"synthetic clip {clip_id} ({family})")
        if not np.isfinite(feats).all():
            raise RuntimeError(f"synthetic clip {clip_id} ({family}) produced non-finite features")
        joints = joints_from_features(feats).numpy().astype(np.float32)
        save_npy(root / "new_joint_vecs" / f"{clip_id}.npy", feats)
        save_npy(root / "new_joints" / f"{clip_id}.npy", joints)
        with atomic_write(root / "texts" / f"{clip_id}.txt", "w") as f:
            f.write("".join(text_line(c) + "\n" for c in captions))
        rows.append(f"{clip_id},{family},{int(clip.locomotion)},{len(feats)}")
    return rows


def write_humanml3d(root: str | Path, n_clips: int, seed: int, progress: bool = True,
                    pool: Executor | None = None) -> dict:
    """Write ``n_clips`` clips under ``root`` (the ``humanml3d/`` folder), in ``pool``'s processes
    when given. Returns counts and paths."""
    from sceneadapt.motion import Normalizer

    root = Path(root)
    schedule = family_schedule(n_clips, seed)
    items = list(enumerate(schedule))
    size = max(8, min(100, -(-n_clips // 16)))  # clips a task: a few seconds of work, >= 16 tasks when small
    chunks = [items[k : k + size] for k in range(0, len(items), size)]
    bar = tqdm(total=len(items), desc="text-motion clips", unit="clip", disable=not progress)
    rows: list[str] = []
    if pool is None:
        for chunk in chunks:
            rows += write_clips(root, chunk, seed)
            bar.update(len(chunk))
    else:
        for chunk, job in [(c, pool.submit(write_clips, root, c, seed)) for c in chunks]:
            rows += job.result()  # in submission order: clips.csv lists the clips by index
            bar.update(len(chunk))
    bar.close()
    ids = [f"{i:06d}" for i, _ in items]
    vec_paths = [root / "new_joint_vecs" / f"{clip_id}.npy" for clip_id in ids]

    order = list(np.random.default_rng([seed, 3]).permutation(ids))
    cuts = np.cumsum([int(round(frac * len(order))) for _, frac in SPLITS[:-1]])
    parts = dict(zip([s for s, _ in SPLITS], np.split(np.array(order, dtype=object), cuts)))
    parts = {k: sorted(v) for k, v in parts.items()}
    parts["train_val"] = sorted(parts["train"] + parts["val"])
    parts["all"] = sorted(ids)
    for name, members in parts.items():
        with atomic_write(root / f"{name}.txt", "w") as f:
            f.write("".join(m + "\n" for m in members))
    with atomic_write(root / "clips.csv", "w") as f:
        f.write("id,family,locomotion,frames\n" + "".join(r + "\n" for r in rows))
    norm = Normalizer.from_features(np.load(p, allow_pickle=False) for p in vec_paths)
    norm.save(root)
    remove_stale(root, {"new_joint_vecs": ".npy", "new_joints": ".npy", "texts": ".txt"}, set(ids), r"\d{6}")
    return {"dir": str(root), "clips": len(ids), "splits": {k: len(v) for k, v in parts.items()},
            "families": len(set(schedule))}
