"""Per-sample scores of generated (or real) motion: plain arrays, one value per clip, saved in each row's record
per replication (:mod:`sceneadapt.eval.assemble`), so every number in the report can be recomputed from disk;
:mod:`sceneadapt.eval.scores` reduces them to one replication's metrics."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch

from sceneadapt.datamodules.batch import lengths_to_pad_mask


def scene_scores(world_joints: torch.Tensor, lengths: torch.Tensor, sdfs: Sequence[Any]) -> dict[str, np.ndarray]:
    """Per-clip collision sums (paper "Evaluation Metrics", δ = 2 cm) from one SDF pass.

    Returns ``valid_frames``, ``colliding_frames``, ``depth_sum`` (Σ per-frame max depth over
    colliding frames), ``joint_fraction_sum`` (Σ colliding-joint fraction over colliding frames),
    each ``(B,)``, and the per-frame max depths of all colliding frames, ``colliding_depth (M,)``,
    clip ``i``'s at ``colliding_offsets[i]:colliding_offsets[i + 1]``.
    """
    from sceneadapt.metrics.scene import frame_collisions

    fc = frame_collisions(world_joints, list(sdfs), ~lengths_to_pad_mask(lengths, world_joints.shape[1]))
    depth = torch.where(fc.colliding, fc.max_depth, 0.0)
    counts = fc.colliding.sum(1)
    return {
        "valid_frames": fc.valid.sum(1).numpy().astype(np.int64),
        "colliding_frames": counts.numpy().astype(np.int64),
        "depth_sum": depth.sum(1).numpy().astype(np.float64),
        "joint_fraction_sum": torch.where(fc.colliding, fc.joint_fraction, 0.0).sum(1).numpy().astype(np.float64),
        "colliding_depth": fc.max_depth[fc.colliding].numpy().astype(np.float64),
        "colliding_offsets": np.concatenate([[0], np.cumsum(counts.numpy())]).astype(np.int64),
    }


def concat_records(parts: list[dict]) -> dict[str, np.ndarray]:
    """Per-batch score dicts -> one record: arrays concatenated, ``colliding_offsets`` rebuilt."""
    rec = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "colliding_offsets"}
    if "colliding_frames" in rec:
        rec["colliding_offsets"] = np.concatenate([[0], np.cumsum(rec["colliding_frames"])]).astype(np.int64)
    return rec


def coverage_scores(canonical_joints: torch.Tensor, lengths: torch.Tensor, spec) -> dict[str, np.ndarray]:
    """``inside_frames (B,)``: valid frames whose pelvis lies inside the local grid ``spec`` (canonical
    frame); ``grid_coverage`` is their share of the valid frames (:func:`~sceneadapt.eval.scores.scene_metrics`).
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
