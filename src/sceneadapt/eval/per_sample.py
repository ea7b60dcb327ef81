"""Per-sample scores of generated (or real) motion: plain arrays, one value per clip, saved in each row's record
per replication (:mod:`sceneadapt.eval.assemble`), so every number in the report can be recomputed from disk;
:mod:`sceneadapt.eval.scores` reduces them to one replication's metrics."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch

from sceneadapt.datamodules.batch import lengths_to_pad_mask
from sceneadapt.eval.registry import Clips, per_sample_scores


def scene_scores(world_joints: torch.Tensor, lengths: torch.Tensor, sdfs: Sequence[Any]) -> dict[str, np.ndarray]:
    """Per-clip collision sums (paper "Evaluation Metrics", δ = 2 cm) from one SDF pass.

    Returns ``valid_frames``, ``colliding_frames``, ``depth_sum`` (Σ per-frame max depth over
    colliding frames), ``joint_fraction_sum`` (Σ colliding-joint fraction over colliding frames),
    each ``(B,)``, and the per-frame max depths of all colliding frames, ``colliding_depth (M,)``,
    clip ``i``'s at ``colliding_offsets[i]:colliding_offsets[i + 1]``.
    """
    from sceneadapt.metrics.scene import CollisionSums, frame_collisions

    fc = frame_collisions(world_joints, list(sdfs), ~lengths_to_pad_mask(lengths, world_joints.shape[1]))
    sums = CollisionSums.of(fc, per_clip=True)
    counts = sums.colliding_frames.numpy()
    return {
        "valid_frames": sums.valid_frames.numpy().astype(np.int64),
        "colliding_frames": counts.astype(np.int64),
        "depth_sum": sums.depth_sum.numpy().astype(np.float64),
        "joint_fraction_sum": sums.joint_fraction_sum.numpy().astype(np.float64),
        "colliding_depth": fc.max_depth[fc.colliding].numpy().astype(np.float64),
        "colliding_offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
    }


def concat_records(parts: list[dict]) -> dict[str, np.ndarray]:
    """Per-batch score dicts -> one record: arrays concatenated, ``colliding_offsets`` rebuilt."""
    rec = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "colliding_offsets"}
    if "colliding_frames" in rec:
        rec["colliding_offsets"] = np.concatenate([[0], np.cumsum(rec["colliding_frames"])]).astype(np.int64)
    return rec


def coverage_scores(canonical_joints: torch.Tensor, lengths: torch.Tensor, spec) -> dict[str, np.ndarray]:
    """``inside_frames (B,)``: valid frames whose pelvis lies inside the local grid ``spec`` (canonical
    frame); ``grid_coverage`` is their share of the valid frames (:mod:`sceneadapt.eval.registry`).
    ``start_offset (B,)``: the first frame's pelvis distance in x, z (m) from the canonical start, which
    the clip is placed at (the entry's start pose: the paper's first-frame position)."""
    inside = spec.covers(canonical_joints[:, :, 0].double()) & ~lengths_to_pad_mask(lengths, canonical_joints.shape[1])
    start = canonical_joints[:, 0, 0][:, [0, 2]].double().norm(dim=-1)
    return {"inside_frames": inside.sum(1).numpy().astype(np.int64), "start_offset": start.numpy()}


def inbetween_scores(pred_joints: torch.Tensor, gt_joints: torch.Tensor, key_mask: torch.Tensor,
                     lengths: torch.Tensor, fps: float) -> dict[str, np.ndarray]:
    """Per-clip MJPE at keyframes / over valid frames (m) and the two skating ratios (docs/facts.md §3.3, §6).

    ``mjpe_key_local`` / ``mjpe_all_local`` are the same MJPEs of root-relative joints (every frame's pelvis
    moved to the origin): next to ``mjpe_key`` / ``mjpe_all`` they tell the root's path from the pose."""
    from sceneadapt.metrics.functional import foot_skating, keyframe_mjpe, skating_ratio

    valid = ~lengths_to_pad_mask(lengths, pred_joints.shape[1])
    key_err, has_key, all_err, _ = keyframe_mjpe(pred_joints, gt_joints, key_mask & valid, valid)
    local_key, _, local_all, _ = keyframe_mjpe(pred_joints - pred_joints[:, :, :1], gt_joints - gt_joints[:, :, :1],
                                               key_mask & valid, valid)
    return {
        "mjpe_key": np.asarray(key_err, np.float64), "has_key": np.asarray(has_key, bool),
        "mjpe_key_local": np.asarray(local_key, np.float64),
        "mjpe_all": np.asarray(all_err, np.float64), "mjpe_all_local": np.asarray(local_all, np.float64),
        "foot_skating": np.asarray(foot_skating(pred_joints, valid, fps=fps), np.float64),
        "skating_ratio": np.asarray(skating_ratio(pred_joints, valid, fps=fps), np.float64),
    }


def batch_scores(clips: Clips, sdfs: Sequence[Any] | None = None, grid_spec=None) -> dict[str, np.ndarray]:
    """Every per-sample array of one batch of a row: the collision sums of ``clips.joints`` against ``sdfs`` (one
    per clip; scene tables), the grid coverage and start offset of ``clips.canonical`` in ``grid_spec``, the
    keyframe errors and skating against ``clips.reference`` (inbetweening rows), and every registered metric's
    (:func:`~sceneadapt.eval.registry.per_sample_scores`)."""
    out = {}
    if sdfs is not None:
        out.update(scene_scores(clips.joints, clips.lengths, sdfs))
    if grid_spec is not None:
        out.update(coverage_scores(clips.canonical, clips.lengths, grid_spec))
    if clips.reference is not None:
        out.update(inbetween_scores(clips.canonical, clips.reference, clips.key_mask, clips.lengths, clips.fps))
    return {**out, **per_sample_scores(clips)}
