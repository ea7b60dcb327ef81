"""Feature normalisation statistics (docs/facts.md §1.3 step 4, §3.1 for the abs-root form)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable, TypeVar

import numpy as np
import torch

from sceneadapt.errors import InputError
from sceneadapt.io import load_npy, save_npy
from sceneadapt.motion.skeleton import FEATURE_DIM, FEATURE_GROUPS

ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)


class Normalizer:
    """``(x - mean) / std`` over the last (263) axis, for numpy arrays and torch tensors.

    Build from arrays, from the released ``Mean.npy``/``Std.npy`` (:meth:`from_files`), or from a
    corpus with the reference's group-averaged std (:meth:`from_features`). Tensors are
    normalised on their own device and dtype.
    """

    def __init__(self, mean: np.ndarray, std: np.ndarray):
        mean = np.asarray(mean, dtype=np.float32)
        std = np.asarray(std, dtype=np.float32)
        for name, arr in (("mean", mean), ("std", std)):
            if arr.shape != (FEATURE_DIM,):
                raise InputError(None, f"{name} must have shape ({FEATURE_DIM},), got {arr.shape}")
            if not np.isfinite(arr).all():
                raise InputError(None, f"{name} contains NaN/inf values")
        if (std <= 0).any():
            raise InputError(None, f"std has {int((std <= 0).sum())} zero or negative entries")
        self.mean, self.std = mean, std
        self._cache: dict[tuple[torch.device, torch.dtype], tuple[torch.Tensor, torch.Tensor]] = {}

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_files(cls, mean_path: str | os.PathLike, std_path: str | os.PathLike) -> "Normalizer":
        """Load ``Mean.npy``/``Std.npy``: (263,) finite floats, no zero in std (InputError naming the file)."""
        mean = load_npy(mean_path, shape=(FEATURE_DIM,), finite=True, dtype_kind="f")
        std = load_npy(std_path, shape=(FEATURE_DIM,), finite=True, dtype_kind="f")
        if (std <= 0).any():
            bad = np.flatnonzero(std <= 0)
            raise InputError(std_path, f"std has {len(bad)} zero or negative entries (first at index {bad[0]})")
        return cls(mean, std)

    @classmethod
    def from_features(cls, clips: Iterable[np.ndarray]) -> "Normalizer":
        """Statistics over all frames of ``(T, 263)`` clips, then each std group -> its group mean.

        The reference ``cal_mean_variance`` procedure (population std, float64 accumulation by
        Chan's parallel update so a long corpus stays accurate); clips with NaN/inf are skipped
        as the reference skips them.
        """
        count, mean, m2 = 0, np.zeros(FEATURE_DIM), np.zeros(FEATURE_DIM)
        for clip in clips:
            clip = np.asarray(clip, dtype=np.float64)
            if clip.ndim != 2 or clip.shape[1] != FEATURE_DIM:
                raise InputError(None, f"clips must be (T, {FEATURE_DIM}), got {clip.shape}")
            if len(clip) == 0 or not np.isfinite(clip).all():
                continue
            n = len(clip)
            clip_mean = clip.mean(0)
            clip_m2 = ((clip - clip_mean) ** 2).sum(0)
            delta = clip_mean - mean
            total = count + n
            mean = mean + delta * n / total
            m2 = m2 + clip_m2 + delta**2 * count * n / total
            count = total
        if count == 0:
            raise InputError(None, "no finite clips to compute statistics from")
        std = np.sqrt(m2 / count)
        for group in FEATURE_GROUPS.values():
            std[group] = std[group].mean()
        if (std <= 0).any():
            names = [k for k, g in FEATURE_GROUPS.items() if (std[g] <= 0).any()]
            raise InputError(None, f"feature groups {names} are constant over the corpus (std 0)")
        return cls(mean, std)

    # -- use -----------------------------------------------------------------------------------
    def _stats(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        key = (like.device, like.dtype)
        if key not in self._cache:
            self._cache[key] = (
                torch.as_tensor(self.mean, device=like.device, dtype=like.dtype),
                torch.as_tensor(self.std, device=like.device, dtype=like.dtype),
            )
        return self._cache[key]

    def normalize(self, x: ArrayT) -> ArrayT:
        """(..., 263) raw features -> normalised features (same type, device and dtype)."""
        if x.shape[-1] != FEATURE_DIM:
            raise InputError(None, f"features must be (..., {FEATURE_DIM}), got {tuple(x.shape)}")
        if isinstance(x, torch.Tensor):
            mean, std = self._stats(x)
            return (x - mean) / std
        return ((x - self.mean) / self.std).astype(np.result_type(x.dtype, np.float32), copy=False)

    def denormalize(self, x: ArrayT) -> ArrayT:
        """(..., 263) normalised features -> raw features (same type, device and dtype)."""
        if x.shape[-1] != FEATURE_DIM:
            raise InputError(None, f"features must be (..., {FEATURE_DIM}), got {tuple(x.shape)}")
        if isinstance(x, torch.Tensor):
            mean, std = self._stats(x)
            return x * std + mean
        return (x * self.std + self.mean).astype(np.result_type(x.dtype, np.float32), copy=False)

    # -- persistence -----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, np.ndarray]:
        """``{"mean": (263,), "std": (263,)}`` float32 arrays, for checkpoints."""
        return {"mean": self.mean.copy(), "std": self.std.copy()}

    @classmethod
    def from_dict(cls, state: dict) -> "Normalizer":
        missing = {"mean", "std"} - set(state)
        if missing:
            raise InputError(None, f"normalizer state lacks {sorted(missing)}")
        to_np = lambda v: v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else np.asarray(v)  # noqa: E731
        return cls(to_np(state["mean"]), to_np(state["std"]))

    def save(self, directory: str | os.PathLike, mean_name: str = "Mean.npy", std_name: str = "Std.npy") -> None:
        """Write ``Mean.npy`` and ``Std.npy`` into ``directory``, each atomically."""
        directory = Path(directory)
        save_npy(directory / mean_name, self.mean)
        save_npy(directory / std_name, self.std)

    def __repr__(self) -> str:
        return f"Normalizer(mean[:4]={self.mean[:4]}, std[:4]={self.std[:4]})"
