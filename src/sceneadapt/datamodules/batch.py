"""The batch contract shared by every DataModule, and the collate that builds it.

A DataModule's dataset yields one :class:`MotionSample` dict per clip; :func:`collate_motion`
pads and stacks them into the batch every stage consumes::

    motion    (B, T, 263) float32  normalised, exactly zero past each length (T = max_frames, or
                                   the longest length rounded up to ``pad_multiple``)
    pad_mask  (B, T) bool          True = padded frame
    lengths   (B,) int64
    text      list[str]            caption ("" = none / the null text)
    text_emb  (B, D) float32       embedding of ``text``; zeros for ""
    tokens    list[str]            HumanML3D word/POS token field (for evaluators)
    name      list[str]            clip ids
    has_scene (B,) bool            False for text-motion clips (Stage 2 uses the null scene)
    scene     (B, 1, 24, 24, 24)   float32 occupancy, only when some sample carries a scene
    loss_frames () float32         the frames the batch stands for, only in length-bucketed batches:
                                   their loss is weighed by (valid frames / loss_frames), so a batch
                                   of short clips counts by its frames (datamodules/bucketing.py)

Padding is zero *in normalised space* (MDM, docs/facts.md §1.5). A dataset may yield raw
windows and let the collate's ``transform`` convert and normalise the padded batch in one
vectorised call (it must be causal along T, so padding cannot leak into valid frames).
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence, TypedDict

import numpy as np
import torch
from torch import Tensor

from sceneadapt.errors import InputError

FEATURE_DIM = 263
SCENE_SHAPE = (1, 24, 24, 24)
BATCH_KEYS = ("motion", "pad_mask", "lengths", "text", "text_emb", "tokens", "name", "has_scene")


class MotionSample(TypedDict, total=False):
    """One clip before collation. ``motion`` is ``(L, 263)``, not padded: normalised, or raw when
    the collate has a ``transform``."""

    motion: np.ndarray | torch.Tensor
    text: str
    text_emb: torch.Tensor  # (D,)
    tokens: str
    name: str
    scene: torch.Tensor  # (1, 24, 24, 24), scene clips only


def lengths_to_pad_mask(lengths: torch.Tensor, max_frames: int) -> torch.Tensor:
    """``(B,)`` lengths -> ``(B, max_frames)`` bool, True where the frame is padding."""
    return torch.arange(max_frames, device=lengths.device)[None, :] >= lengths[:, None]


def collate_motion(
    samples: Sequence[MotionSample],
    max_frames: int,
    transform: Callable[[torch.Tensor], torch.Tensor] | None = None,
    pad_multiple: int | None = None,
    loss_frames: float | None = None,
) -> dict[str, Any]:
    """Pad ``(L_i, F)`` motions to ``(B, max_frames, F)`` and stack the rest (see module docstring).

    ``pad_multiple``: pad only to the longest length rounded up to a multiple of it (at most
    ``max_frames``), for length-bucketed batches (:mod:`~sceneadapt.datamodules.bucketing`).
    ``loss_frames``: stored as ``batch["loss_frames"]`` (the frames a bucketed batch stands for).

    ``transform`` maps the zero-padded ``(B, T', F)`` batch (T' = the longest length) to model
    input (e.g. abs-root conversion + normalisation), in place or not; padded frames are zeroed
    again afterwards.
    """
    if not samples:
        raise ValueError("collate_motion needs at least one sample")
    feat = samples[0]["motion"].shape[-1]
    bsz = len(samples)
    motions = [torch.as_tensor(s["motion"]) for s in samples]
    for i, m in enumerate(motions):
        if m.ndim != 2 or m.shape[1] != feat or not 1 <= m.shape[0] <= max_frames:
            name = samples[i].get("name", i)
            raise ValueError(f"sample {name}: motion {tuple(m.shape)} does not fit ({max_frames}, {feat})")
    lengths = torch.tensor([m.shape[0] for m in motions], dtype=torch.int64)
    if pad_multiple:
        max_frames = min(max_frames, -(-int(lengths.max()) // pad_multiple) * pad_multiple)
    motion = torch.zeros(bsz, max_frames, feat, dtype=torch.float32)
    for i, m in enumerate(motions):
        motion[i, : m.shape[0]] = m
    pad_mask = lengths_to_pad_mask(lengths, max_frames)
    if transform is not None:
        # Only up to the longest clip: frames past it stay zero. The transform may work in place.
        longest = int(lengths.max())
        view = motion[:, :longest]
        out = transform(view)
        if out is not view:
            view.copy_(out)
        view.masked_fill_(pad_mask[:, :longest, None], 0.0)
    batch: dict[str, Any] = {
        "motion": motion,
        "pad_mask": pad_mask,
        "lengths": lengths,
        "text": [s.get("text", "") for s in samples],
        "text_emb": torch.stack([torch.as_tensor(s["text_emb"], dtype=torch.float32) for s in samples]),
        "tokens": [s.get("tokens", "") for s in samples],
        "name": [s.get("name", "") for s in samples],
        "has_scene": torch.tensor(["scene" in s for s in samples], dtype=torch.bool),
    }
    if batch["has_scene"].any():
        scene = torch.zeros(bsz, *SCENE_SHAPE, dtype=torch.float32)
        for i, s in enumerate(samples):
            if "scene" in s:
                scene[i] = torch.as_tensor(s["scene"], dtype=torch.float32).reshape(SCENE_SHAPE)
        batch["scene"] = scene
    if loss_frames is not None:
        batch["loss_frames"] = torch.tensor(float(loss_frames), dtype=torch.float32)
    return batch


class MotionCollate:
    """Picklable ``collate_fn`` (DataLoader workers need one): ``MotionCollate(196)(samples)``."""

    def __init__(
        self,
        max_frames: int,
        transform: Callable[[torch.Tensor], torch.Tensor] | None = None,
        pad_multiple: int | None = None,
        loss_frames: float | None = None,
    ):
        self.max_frames = int(max_frames)
        self.transform = transform
        self.pad_multiple = pad_multiple
        self.loss_frames = loss_frames

    def __call__(self, samples: Sequence[MotionSample]) -> dict[str, Any]:
        return collate_motion(samples, self.max_frames, self.transform, self.pad_multiple, self.loss_frames)


def check_batch(batch: Mapping[str, Any], feature_dim: int = FEATURE_DIM) -> None:
    """Assert ``batch`` follows the contract above (for tests of every DataModule and stage)."""
    missing = [k for k in BATCH_KEYS if k not in batch]
    if missing:
        raise AssertionError(f"batch lacks {missing}")
    motion, mask, lengths = batch["motion"], batch["pad_mask"], batch["lengths"]
    if motion.ndim != 3 or motion.shape[2] != feature_dim or motion.dtype != torch.float32:
        raise AssertionError(f"motion must be (B, T, {feature_dim}) float32, got {tuple(motion.shape)} {motion.dtype}")
    bsz, frames = motion.shape[:2]
    if mask.shape != (bsz, frames) or mask.dtype != torch.bool:
        raise AssertionError(f"pad_mask must be ({bsz}, {frames}) bool")
    if lengths.shape != (bsz,) or lengths.dtype != torch.int64 or not ((lengths >= 1) & (lengths <= frames)).all():
        raise AssertionError("lengths must be (B,) int64 in [1, T]")
    if not torch.equal(mask, lengths_to_pad_mask(lengths, frames)):
        raise AssertionError("pad_mask disagrees with lengths")
    if motion[mask].count_nonzero() != 0:
        raise AssertionError("motion is not zero on padded frames")
    if not torch.isfinite(motion).all():
        raise AssertionError("motion has NaN/inf")
    emb = batch["text_emb"]
    if emb.ndim != 2 or emb.shape[0] != bsz or emb.dtype != torch.float32:
        raise AssertionError("text_emb must be (B, D) float32")
    for key in ("text", "tokens", "name"):
        if len(batch[key]) != bsz or not all(isinstance(v, str) for v in batch[key]):
            raise AssertionError(f"{key} must be a list of {bsz} str")
    for i, t in enumerate(batch["text"]):
        if t == "" and emb[i].abs().sum() != 0:
            raise AssertionError("text_emb of the null text must be zeros")
    hs = batch["has_scene"]
    if hs.shape != (bsz,) or hs.dtype != torch.bool:
        raise AssertionError("has_scene must be (B,) bool")
    if "scene" in batch and batch["scene"].shape != (bsz, *SCENE_SHAPE):
        raise AssertionError(f"scene must be (B, {', '.join(map(str, SCENE_SHAPE))})")
    if hs.any() and "scene" not in batch:
        raise AssertionError("has_scene is True somewhere but the batch has no scene")


def sample_keyframe_mask(lengths: Tensor, T: int, stride: int, generator: torch.Generator | None = None) -> Tensor:
    """The paper's training mask (Stage 1): one keyframe every ``stride`` frames with a random phase,
    and the first and last valid frames always keyframes (``m^0 = m^N = 1``).

    Args:
        lengths: ``(B,)`` valid lengths. T: padded length. stride: ``s_k`` (20 = one per second).
    Returns:
        ``(B, T)`` bool, never True past a sample's length.
    """
    if stride < 1:
        raise InputError("keyframe_stride", f"must be >= 1, got {stride}")
    B = lengths.shape[0]
    dev = lengths.device
    phase = torch.randint(0, stride, (B, 1), generator=generator, device="cpu").to(dev)
    frames = torch.arange(T, device=dev)[None, :]
    mask = ((frames - phase) % stride == 0) & (frames < lengths[:, None])
    mask[torch.arange(B, device=dev), 0] = True
    mask[torch.arange(B, device=dev), (lengths - 1).clamp(min=0)] = True
    return mask


def sampling_pad_mask(pad_mask: Tensor) -> Tensor | None:
    """The ``(B, T)`` pad mask a sampling run hands the denoiser: ``None`` when no frame is padded
    (equal lengths), decided once per sample, so no step builds or applies an all-pass attention
    mask; the same outputs to float tolerance."""
    return pad_mask if bool(pad_mask.any()) else None
