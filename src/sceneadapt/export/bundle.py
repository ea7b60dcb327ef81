"""Prompts in bulk: the ``generate --prompts`` file and the ``results.npz`` bundle of a run.

A prompt file holds one caption per line, optionally ending in ``#<seconds>`` (MDM's
``--input_text`` habit, with the length per line); blank lines are skipped::

    a person walks forward and sits down#6
    a person jumps twice

The bundle gathers every sample of a run in one file (MDM's ``results.npy``, pickle-free): joints
``(N, T_max, 22, 3)`` and features ``(N, T_max, 263)`` zero-padded past ``lengths (N,)``, the
``texts (N,)`` and the ``seeds (N,)`` each sample was drawn with.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from sceneadapt.io import atomic_write


def write_bundle(path: str | os.PathLike, joints: Sequence[np.ndarray], features: Sequence[np.ndarray],
                 texts: Sequence[str], seeds: Sequence[int]) -> Path:
    """Write ``results.npz`` from per-sample joints ``(T_i, 22, 3)`` and features ``(T_i, 263)``."""
    lengths = np.array([len(j) for j in joints], dtype=np.int64)
    t_max = int(lengths.max())
    j_all = np.zeros((len(joints), t_max, 22, 3), np.float32)
    f_all = np.zeros((len(joints), t_max, features[0].shape[-1]), np.float32)
    for i, (j, f) in enumerate(zip(joints, features)):
        j_all[i, : len(j)], f_all[i, : len(f)] = j, f
    path = Path(path)
    with atomic_write(path) as fh:
        np.savez(fh, joints=j_all, features=f_all, texts=np.array(list(texts), dtype=np.str_), lengths=lengths,
                 seeds=np.array(list(seeds), dtype=np.int64))
    return path


def read_bundle(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The arrays of a ``results.npz`` (loaded without pickle)."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}
