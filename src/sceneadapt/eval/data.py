"""The real motion behind an evaluation set, and the feature conversions between the stages and the evaluators.

Feature spaces (docs/facts.md §8.2): the stages generate *normalised global-root* features; the
evaluators expect *relative* features normalised with their own statistics. Each generated clip is
therefore de-normalised with the stage's statistics, converted with
:func:`~sceneadapt.motion.to_rel_root` over its valid frames only (its last frame extrapolates the
root velocity, as CondMDI re-extracts and duplicates it) by :func:`to_relative`, and handed to the
evaluator (:mod:`sceneadapt.eval.embedders`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from sceneadapt.datamodules.batch import lengths_to_pad_mask
from sceneadapt.errors import InputError
from sceneadapt.eval.evalset import EvalEntry
from sceneadapt.motion import joints_from_features, to_rel_root


@dataclass
class RealClips:
    """Ground-truth motion of the evaluation-set entries (raw relative features, first
    ``max_frames`` frames of each caption's segment) and of random training clips."""

    entries: list[EvalEntry]
    features: list[np.ndarray]  # (L_i, 263) float32
    lengths: np.ndarray  # (N,) int64
    train_features: list[np.ndarray]
    dropped: int  # entries whose clip the HumanML3D index filtered out


def entry_sample_name(e: EvalEntry) -> str:
    """The HumanML3D index's sample name of an entry: the clip id, or ``id@line`` for a sub-segment."""
    return e.text_id if (e.t_start == 0.0 and e.t_end == 0.0) else f"{e.text_id}@{e.caption_index + 1}"


def load_real_clips(humanml3d: str | Path, entries: list[EvalEntry], split: str, max_frames: int,
                    max_train: int) -> RealClips:
    """Look every entry's segment up in the ``split`` index; also up to ``max_train`` training clips."""
    from sceneadapt.datamodules.humanml3d import HumanML3DDataModule

    dm = HumanML3DDataModule(str(humanml3d), abs_root=False, text_encoder="hash")

    def window(index, i: int) -> np.ndarray:
        row = int(index.clip_offsets[index.clip[i]] + index.start[i])
        n = min(int(index.end[i] - index.start[i]), max_frames)
        return np.array(index.features[row:row + n], dtype=np.float32)

    index = dm.index(split)
    by_name = {str(n): i for i, n in enumerate(index.names)}
    kept, feats = [], []
    for e in entries:
        i = by_name.get(entry_sample_name(e))
        if i is not None:
            kept.append(e)
            feats.append(window(index, i))
    if len(kept) < 32:
        raise InputError(Path(humanml3d) / f"{split}.txt", f"only {len(kept)} evaluation-set entries have a usable "
                         "clip; R-precision needs at least 32")
    train = dm.index("train")
    pick = np.random.default_rng(0).permutation(len(train))[:max_train]
    return RealClips(kept, feats, np.array([len(f) for f in feats], np.int64), [window(train, int(i)) for i in pick],
                     len(entries) - len(kept))


def pad_clips(clips: Sequence[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
    """(L_i, 263) arrays -> zero-padded ``(B, T, 263)`` float32 and ``(B,)`` lengths."""
    lengths = torch.tensor([len(c) for c in clips], dtype=torch.long)
    out = torch.zeros(len(clips), int(lengths.max()), clips[0].shape[-1])
    for i, c in enumerate(clips):
        out[i, : len(c)] = torch.from_numpy(np.asarray(c, np.float32))
    return out, lengths


def to_relative(features_abs: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """De-normalised global-root ``(B, T, 263)`` -> relative features, each clip over its valid frames.

    One batched :func:`~sceneadapt.motion.to_rel_root` (frame t's root velocities read frame t + 1);
    then each clip's last valid frame, which read a padded frame, takes the frame before's root
    velocities, the constant-velocity extrapolation ``to_rel_root`` gives a clip of its own length
    (0 for a one-frame clip). Frames past each length are zero.
    """
    out = to_rel_root(features_abs)
    B, T = out.shape[:2]
    last = (lengths - 1).clamp(min=0)
    rows = torch.arange(B)
    before = out[rows, (lengths - 2).clamp(min=0), :3]
    out[rows, last, :3] = torch.where((lengths >= 2)[:, None], before, torch.zeros_like(before))
    return out.masked_fill(lengths_to_pad_mask(lengths, T)[..., None], 0.0)


def rel_joints(rel_features: torch.Tensor) -> torch.Tensor:
    """Raw relative features ``(B, T, 263)`` -> canonical joints (frame-0 root at the origin)."""
    return joints_from_features(rel_features, abs_root=False)
