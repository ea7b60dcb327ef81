"""What every exporter accepts: joints (T, 22, 3) or 263-d features (T, 263), checked once.

Features are turned into joints with the motion package's recovery (one home); both inputs are
checked for shape and NaN/inf with one clear line naming the source (:class:`InputError`).
"""

from __future__ import annotations

import contextlib
from os import PathLike
from pathlib import Path
from typing import Iterator

import numpy as np

from sceneadapt.errors import InputError
from sceneadapt.motion import FEATURE_DIM, NUM_JOINTS, check_features, joints_from_features


def as_joints(motion: object, abs_root: bool = False, where: str | PathLike | None = None) -> np.ndarray:
    """(T, 22, 3) joints or (T, 263) features (numpy or torch) -> (T, 22, 3) float64 joints.

    ``abs_root`` reads features' channels 0-2 as the global root angle and x/z (the form the
    ``generate`` command saves); HumanML3D ``new_joint_vecs`` files are relative (``False``).
    """
    arr = motion.detach().cpu().numpy() if hasattr(motion, "detach") else np.asarray(motion)
    if arr.dtype.kind not in "fiu":
        raise InputError(where, f"expected numeric joints (T, 22, 3) or features (T, 263), got dtype {arr.dtype}")
    if arr.ndim == 2 and arr.shape[-1] == FEATURE_DIM:
        check_features(arr.astype(np.float32, copy=False), where)
        arr = joints_from_features(arr.astype(np.float32), abs_root=abs_root).numpy()
    elif arr.ndim != 3 or arr.shape[1:] != (NUM_JOINTS, 3):
        raise InputError(where, f"expected joints (T, 22, 3) or features (T, 263), got shape {tuple(arr.shape)}")
    if arr.shape[0] < 1:
        raise InputError(where, "the motion has no frames")
    if not np.isfinite(arr).all():
        raise InputError(where, f"joints contain {int((~np.isfinite(arr)).sum())} NaN/inf values")
    return arr.astype(np.float64)


def check_suffix(path: str | PathLike, allowed: tuple[str, ...]) -> Path:
    """``path`` as a Path whose (lower-case) suffix is one of ``allowed``; else InputError."""
    path = Path(path)
    if path.suffix.lower() not in allowed:
        raise InputError(path, f"unsupported file type {path.suffix or '(none)'!r} (use {' or '.join(allowed)})")
    return path


def check_fps(fps: float, where: str | PathLike | None = None) -> float:
    fps = float(fps)
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(where, f"fps must be a positive number, got {fps}")
    return fps


@contextlib.contextmanager
def output_errors(path: str | PathLike) -> Iterator[None]:
    """Turn an OS failure to write ``path`` (read-only place, disk full) into one InputError line.

    Wrap a :func:`sceneadapt.io.atomic_write` / ``atomic_path`` block: they remove the temporary
    file on failure, so nothing half-written is left either way.
    """
    try:
        yield
    except InputError:
        raise
    except OSError as e:
        raise InputError(path, f"cannot write the output ({e.strerror or type(e).__name__})") from None
