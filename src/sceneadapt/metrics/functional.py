"""Functional twins of the text–motion and motion-quality metrics, for one-off use.

Each function computes on whole arrays (no accumulation, no DDP); the ``Metric`` classes in this
package accumulate states across batches and processes and call these same functions in
``compute()``, so there is one home per formula. Definitions follow docs/facts.md §5.2 (T2M
evaluation), §3.3 (keyframe error) and §6 (foot skating).

Order independence: R-precision, Diversity and MultiModality draw batches / pairs from the set of
accumulated samples. Under DDP the gathered order is rank-major, which differs from a single
process's order, so these metrics first put the samples in a *canonical order* — a seeded hash of
each row's bytes (:func:`canonical_order`). The value then depends only on the set of samples and
the seed, identical on 1 or N processes, and the hash order is as good as a random shuffle (a sort
by value would group similar samples into one batch and bias R-precision low).
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch
from scipy.ndimage import uniform_filter1d

from sceneadapt.errors import InputError

__all__ = [
    "check_embeddings",
    "check_joints",
    "check_frame_mask",
    "canonical_order",
    "frechet_distance",
    "fid",
    "r_precision",
    "mm_dist",
    "diversity",
    "multimodality",
    "keyframe_mjpe",
    "foot_skating",
    "skating_ratio",
    "FEET",
]

FEET = (10, 11)  # L_foot, R_foot of the 22-joint HumanML3D skeleton (docs/facts.md §1.2, §6)


# --------------------------------------------------------------------------- input checks
def check_embeddings(where: str, name: str, emb: torch.Tensor, dim: int | None = None) -> None:
    """Refuse anything but a finite ``(N, D)`` float tensor (``D == dim`` when given)."""
    if not isinstance(emb, torch.Tensor):
        raise InputError(where, f"{name} must be a torch.Tensor, got {type(emb).__name__}")
    if emb.ndim != 2:
        raise InputError(where, f"{name} must have shape (N, D), got {tuple(emb.shape)}")
    if not emb.is_floating_point():
        raise InputError(where, f"{name} must be floating point, got {emb.dtype}")
    if dim is not None and emb.shape[1] != dim:
        raise InputError(where, f"{name} has {emb.shape[1]} features, expected {dim}")
    bad = int((~torch.isfinite(emb)).sum())
    if bad:
        raise InputError(where, f"{name} contains {bad} NaN/inf values")


def check_joints(where: str, name: str, joints: torch.Tensor, batch_frames: tuple[int, int] | None = None) -> None:
    """Refuse anything but a finite ``(B, T, 22, 3)`` float tensor (B, T as given when given)."""
    if not isinstance(joints, torch.Tensor):
        raise InputError(where, f"{name} must be a torch.Tensor, got {type(joints).__name__}")
    if joints.ndim != 4 or joints.shape[2:] != (22, 3):
        raise InputError(where, f"{name} must have shape (B, T, 22, 3), got {tuple(joints.shape)}")
    if batch_frames is not None and tuple(joints.shape[:2]) != tuple(batch_frames):
        raise InputError(where, f"{name} has (B, T) = {tuple(joints.shape[:2])}, expected {tuple(batch_frames)}")
    if not joints.is_floating_point():
        raise InputError(where, f"{name} must be floating point, got {joints.dtype}")
    bad = int((~torch.isfinite(joints)).sum())
    if bad:
        raise InputError(where, f"{name} contains {bad} NaN/inf values")


def check_frame_mask(where: str, name: str, mask: torch.Tensor, batch_frames: tuple[int, int]) -> None:
    """Refuse anything but a bool ``(B, T)`` mask matching the joints' batch and frame count."""
    if not isinstance(mask, torch.Tensor) or mask.dtype != torch.bool:
        got = mask.dtype if isinstance(mask, torch.Tensor) else type(mask).__name__
        raise InputError(where, f"{name} must be a bool tensor, got {got}")
    if tuple(mask.shape) != tuple(batch_frames):
        raise InputError(where, f"{name} must have shape (B, T) = {tuple(batch_frames)}, got {tuple(mask.shape)}")


def _as_np64(x: torch.Tensor | np.ndarray) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def canonical_order(rows: torch.Tensor | np.ndarray, seed: int = 0) -> np.ndarray:
    """Permutation of the rows of ``rows (N, ...)`` that depends only on their values and ``seed``.

    Each row's float32 bytes are hashed (BLAKE2b keyed by the seed); sorting by the hash is a
    pseudo-random shuffle that is the same whatever order the rows arrived in (DDP gathers rank
    by rank). Identical rows tie; they are interchangeable, so the result does not depend on how
    the tie is broken.
    """
    if isinstance(rows, torch.Tensor):
        rows = rows.detach().cpu().numpy()
    flat = np.ascontiguousarray(np.asarray(rows, dtype=np.float32).reshape(len(rows), -1))
    key = int(seed).to_bytes(8, "little", signed=True)
    digests = np.fromiter(
        (int.from_bytes(hashlib.blake2b(r.tobytes(), digest_size=8, key=key).digest(), "little")
         for r in flat),
        dtype=np.uint64,
        count=len(flat),
    )
    return np.argsort(digests, kind="stable")


# --------------------------------------------------------------------------- FID
def frechet_distance(mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray) -> float:
    """Fréchet distance between N(mu1, sigma1) and N(mu2, sigma2) (docs/facts.md §5.2).

    d² = |mu1 − mu2|² + tr(S1) + tr(S2) − 2 tr((S1 S2)^½). The trace term is computed as
    Σ sqrt(eig(A S2 A)) with A = S1^½ (both symmetric PSD, so ``eigh`` applies and the result is
    real), which avoids the complex/NaN results ``sqrtm`` of a non-symmetric product can give; it
    is the same quantity because S1 S2 is similar to A S2 A.
    """
    mu1, mu2 = np.atleast_1d(mu1).astype(np.float64), np.atleast_1d(mu2).astype(np.float64)
    s1, s2 = np.atleast_2d(sigma1).astype(np.float64), np.atleast_2d(sigma2).astype(np.float64)
    s1, s2 = (s1 + s1.T) / 2, (s2 + s2.T) / 2
    w1, v1 = np.linalg.eigh(s1)
    root1 = (v1 * np.sqrt(np.clip(w1, 0.0, None))) @ v1.T
    inner = root1 @ s2 @ root1
    w = np.linalg.eigvalsh((inner + inner.T) / 2)
    tr_covmean = float(np.sqrt(np.clip(w, 0.0, None)).sum())
    diff = mu1 - mu2
    return float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * tr_covmean)


def _gaussian(emb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # np.cov with rowvar=False: unbiased (N − 1), as the reference (docs/facts.md §5.2)
    return emb.mean(axis=0), np.atleast_2d(np.cov(emb, rowvar=False))


def fid(real: torch.Tensor | np.ndarray, fake: torch.Tensor | np.ndarray) -> float:
    """FID between two embedding sets ``real (N, D)`` and ``fake (M, D)``; N, M ≥ 2."""
    a, b = _as_np64(real), _as_np64(fake)
    if len(a) < 2 or len(b) < 2:
        raise InputError("FID", f"needs at least 2 real and 2 generated embeddings, got {len(a)} and {len(b)}")
    return frechet_distance(*_gaussian(a), *_gaussian(b))


# --------------------------------------------------------------------------- R-precision, MM-Dist
def _pairwise_euclidean(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
    return np.sqrt(np.clip(d2, 0.0, None))


def r_precision(
    text_emb: torch.Tensor | np.ndarray,
    motion_emb: torch.Tensor | np.ndarray,
    top_k: int = 3,
    batch_size: int = 32,
    seed: int | None = 0,
) -> np.ndarray:
    """Top-1..k retrieval accuracy of motions from texts, in batches of exactly ``batch_size``.

    Reference-facts §5.2: within each batch, the text × motion Euclidean distance matrix is
    argsorted per text; a top-k hit when the matching motion is among the k nearest. Hit counts
    are summed over batches and divided by the number of samples in full batches (a last partial
    batch is dropped, as the reference's loader does). ``seed=None`` keeps the given order;
    otherwise the pairs are put in :func:`canonical_order` first. Returns ``(top_k,)`` float64.
    """
    t, m = _as_np64(text_emb), _as_np64(motion_emb)
    n = len(t)
    if n < batch_size:
        raise InputError("RPrecision", f"needs at least {batch_size} text–motion pairs (batches of exactly "
                         f"{batch_size}), got {n}")
    if seed is not None:
        order = canonical_order(np.concatenate([t, m], axis=1), seed)
        t, m = t[order], m[order]
    n_used = (n // batch_size) * batch_size
    hits = np.zeros(top_k, dtype=np.float64)
    for s in range(0, n_used, batch_size):
        dist = _pairwise_euclidean(t[s:s + batch_size], m[s:s + batch_size])
        # rank of the matching motion for each text; stable sort so ties resolve to the lower index
        ranks = np.argsort(dist, axis=1, kind="stable")
        correct = ranks == np.arange(batch_size)[:, None]
        hits += correct[:, :top_k].cumsum(axis=1).sum(axis=0)
    return hits / n_used


def mm_dist(text_emb: torch.Tensor | np.ndarray, motion_emb: torch.Tensor | np.ndarray) -> float:
    """Multimodal distance: mean Euclidean distance of matched text–motion pairs (= trace / N)."""
    t, m = _as_np64(text_emb), _as_np64(motion_emb)
    return float(np.linalg.norm(t - m, axis=1).mean())


# --------------------------------------------------------------------------- Diversity, MultiModality
def diversity(emb: torch.Tensor | np.ndarray, pairs: int = 300, seed: int | None = 0) -> float:
    """Mean L2 over ``pairs`` random pairs: two independent index draws without replacement
    (docs/facts.md §5.2). Needs more than ``pairs`` samples."""
    e = _as_np64(emb)
    if len(e) <= pairs:
        raise InputError("Diversity", f"needs more than pairs={pairs} embeddings, got {len(e)}")
    if seed is not None:
        e = e[canonical_order(e, seed)]
    rng = np.random.default_rng(seed)
    first = rng.choice(len(e), pairs, replace=False)
    second = rng.choice(len(e), pairs, replace=False)
    return float(np.linalg.norm(e[first] - e[second], axis=1).mean())


def multimodality(
    emb: torch.Tensor | np.ndarray,
    caption_ids: torch.Tensor | np.ndarray,
    pairs: int = 10,
    seed: int | None = 0,
) -> float:
    """Mean L2 between random pairs of generations of the same caption (docs/facts.md §5.2).

    For every caption id (in sorted order), ``pairs`` first and ``pairs`` second indices are drawn
    without replacement among that caption's generations; the result is the mean over all pairs.
    Every caption needs at least ``pairs`` generations.
    """
    e = _as_np64(emb)
    ids = caption_ids.detach().cpu().numpy() if isinstance(caption_ids, torch.Tensor) else np.asarray(caption_ids)
    rng = np.random.default_rng(seed)
    dists = []
    for cid in np.unique(ids):
        group = e[ids == cid]
        if len(group) < pairs:
            raise InputError("MultiModality", f"caption id {cid} has {len(group)} generations, needs at least "
                             f"pairs={pairs}")
        if seed is not None:
            group = group[canonical_order(group, seed)]
        first = rng.choice(len(group), pairs, replace=False)
        second = rng.choice(len(group), pairs, replace=False)
        dists.append(np.linalg.norm(group[first] - group[second], axis=1))
    if not dists:
        raise InputError("MultiModality", "no embeddings were given")
    return float(np.concatenate(dists).mean())


# --------------------------------------------------------------------------- keyframe error
def keyframe_mjpe(
    pred_joints: torch.Tensor,
    gt_joints: torch.Tensor,
    key_mask: torch.Tensor,
    valid: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-sequence mean joint position errors (metres), docs/facts.md §3.3 (``traj_only=False``).

    pred_joints, gt_joints (B, T, J, 3); key_mask (B, T) bool, True = keyframe; valid (B, T) bool,
    True = real frame (None: all frames). The per-frame error is the mean over joints of the 3-D
    L2; "key" averages it over a sequence's valid keyframes, "all" over its valid frames.
    Returns (key_err (B,), has_key (B,) bool, all_err (B,), has_frames (B,) bool).
    """
    err = torch.linalg.vector_norm(pred_joints.double() - gt_joints.double(), dim=-1).mean(-1)  # (B, T)
    valid = torch.ones_like(key_mask, dtype=torch.bool) if valid is None else valid.bool()
    key = key_mask.bool() & valid
    n_key, n_all = key.sum(1), valid.sum(1)
    key_err = (err * key).sum(1) / n_key.clamp(min=1)
    all_err = (err * valid).sum(1) / n_all.clamp(min=1)
    return key_err, n_key > 0, all_err, n_all > 0


# --------------------------------------------------------------------------- skating
def _valid_lengths(joints: torch.Tensor, valid: torch.Tensor | None) -> np.ndarray:
    b, t = joints.shape[:2]
    if valid is None:
        return np.full(b, t, dtype=np.int64)
    v = valid.bool().cpu().numpy()
    lengths = v.sum(1)
    # a valid mask is a prefix of each sequence (frames past the length are padding)
    if not np.array_equal(v, np.arange(t)[None, :] < lengths[:, None]):
        raise InputError("skating", "mask must be True on a prefix of frames (valid frames, then padding)")
    return lengths


def foot_skating(
    joints: torch.Tensor,
    valid: torch.Tensor | None = None,
    *,
    fps: float = 20.0,
    height_thresh: float = 0.05,
    speed_thresh: float = 0.5,
    window: int = 5,
    padded_denominator: bool = False,
    feet: tuple[int, int] = FEET,
) -> np.ndarray:
    """GMD foot-skating ratio per sequence (docs/facts.md §6). joints (B, T, 22, 3), Y up, metres.

    For transition t → t+1 of either foot: contact = y < height_thresh in both frames; skating =
    contact ∧ xz speed > speed_thresh (m/s, speed = |Δxz|·fps) ∧ the ``window``-frame
    ``uniform_filter1d`` (mode 'constant', zeros outside) of the speed > speed_thresh. Only the
    L − 1 transitions inside a sequence's valid length L are looked at (the filter sees zeros past
    them). The ratio divides the count by L − 1, or by T − 1 with ``padded_denominator=True`` (the
    reference's padded length, 196 → 195). With ``valid=None`` and ``padded_denominator=True``
    this is the reference computation exactly. Returns (B,) float64.
    """
    lengths = _valid_lengths(joints, valid)
    feet_xyz = joints[:, :, list(feet), :].detach().double().cpu().numpy()  # (B, T, 2, 3)
    t_max = feet_xyz.shape[1]
    out = np.zeros(len(feet_xyz), dtype=np.float64)
    for i, length in enumerate(lengths):
        if length < 2:
            continue
        f = feet_xyz[i, :length]
        speed = np.linalg.norm(f[1:, :, [0, 2]] - f[:-1, :, [0, 2]], axis=-1) * fps  # (L-1, 2)
        speed_avg = uniform_filter1d(speed, size=window, axis=0, mode="constant", cval=0.0)
        contact = (f[:-1, :, 1] < height_thresh) & (f[1:, :, 1] < height_thresh)
        skating = (contact & (speed > speed_thresh) & (speed_avg > speed_thresh)).any(axis=1)
        out[i] = skating.sum() / ((t_max if padded_denominator else length) - 1)
    return out


def skating_ratio(
    joints: torch.Tensor,
    valid: torch.Tensor | None = None,
    *,
    fps: float = 20.0,
    disp_thresh: float = 5e-3,
    thresh_fps: float = 20.0,
    height_thresh: float = 0.05,
    feet: tuple[int, int] = FEET,
) -> np.ndarray:
    """Marker-style skating ratio (MOJO/SAGA family, docs/facts.md §6) adapted to joints.

    Adaptation (documented, not the reference's markers): the heel markers LHEE/RHEE on a Z-up body
    become joints 10/11 (L_foot/R_foot) with Y up. A transition t → t+1 skates when **both** feet
    have horizontal displacement > the per-frame threshold and |height| < height_thresh in both
    frames. The threshold is ``disp_thresh`` m/frame at ``thresh_fps`` (5e-3 m/frame at 20 fps =
    0.1 m/s by default); clips at another ``fps`` use the same speed, i.e. disp_thresh ·
    thresh_fps / fps per frame. The reference's frame rate for its 5e-3 threshold was not verified,
    so the default applies it per frame at HumanML3D's 20 fps. Ratio = count / (L − 1) over each
    sequence's valid transitions. Returns (B,) float64.
    """
    lengths = _valid_lengths(joints, valid)
    feet_xyz = joints[:, :, list(feet), :].detach().double().cpu().numpy()
    per_frame = disp_thresh * thresh_fps / fps
    out = np.zeros(len(feet_xyz), dtype=np.float64)
    for i, length in enumerate(lengths):
        if length < 2:
            continue
        f = feet_xyz[i, :length]
        disp = np.linalg.norm(f[1:, :, [0, 2]] - f[:-1, :, [0, 2]], axis=-1)  # (L-1, 2)
        low = (np.abs(f[:-1, :, 1]) < height_thresh) & (np.abs(f[1:, :, 1]) < height_thresh)
        skating = ((disp > per_frame) & low).all(axis=1)
        out[i] = skating.sum() / (length - 1)
    return out


def root_displacement(joints: torch.Tensor | np.ndarray, lengths: torch.Tensor | np.ndarray) -> np.ndarray:
    """``(N, T, J, 3)`` joints, ``(N,)`` valid lengths -> ``(N,)`` each clip's pelvis (joint 0) horizontal
    start-to-end distance in metres: how far a motion goes, so a lower collision rate that comes from
    travelling less can be told apart from better steering.

    >>> j = np.zeros((1, 3, 1, 3)); j[0, 1, 0] = [3.0, 1.0, 4.0]; j[0, 2, 0] = [9.0, 0.0, 9.0]
    >>> root_displacement(j, np.array([2])).round(3).tolist()
    [5.0]
    """
    j, n = _as_np64(joints), np.asarray(_as_np64(lengths), dtype=np.int64)
    last = j[np.arange(len(n)), np.maximum(n - 1, 0), 0]
    return np.linalg.norm((last - j[:, 0, 0])[:, [0, 2]], axis=-1)
