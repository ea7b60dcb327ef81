"""Limits that keep bad or extreme input from exhausting memory, each with an override.

A limit is checked before the allocation it guards and fails as one :class:`InputError` line that
names the input, the size it asks for, and the environment variable that raises the limit (for a
user who really means it, e.g. a long capture or a large scene on a big machine).
"""

from __future__ import annotations

import math
import os
from os import PathLike

from sceneadapt.errors import InputError

# name -> (default, what one unit is): defaults sized for a workstation with 16 GB of memory
DEFAULTS: dict[str, tuple[float, str]] = {
    # BVH Frames x Frame Time: one hour of capture (resampled output frames are duration x fps)
    "SCENEADAPT_MAX_BVH_SECONDS": (3600.0, "seconds of capture"),
    # voxel cells of a scene grid: occupancy + surface (bool) and the SDF (float32), ~6 bytes a cell;
    # 2e8 cells is a 20 m x 5 m x 20 m room at 2 cm
    "SCENEADAPT_MAX_GRID_CELLS": (2.0e8, "voxel cells"),
    # samples drawn by one `generate` call (each a (T, 263) denoising batch row)
    "SCENEADAPT_MAX_SAMPLES": (1024.0, "samples"),
}


def limit(env: str) -> float:
    """The limit named ``env`` (its environment variable if set to a positive number, else the default)."""
    default, _ = DEFAULTS[env]
    raw = os.environ.get(env)
    if raw is None:
        return default
    try:
        value = float(raw)
    except ValueError:
        raise InputError(env, f"must be a positive number, got {raw!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise InputError(env, f"must be a positive number, got {raw!r}")
    return value


def check_limit(where: str | PathLike | None, value: float, env: str, detail: str = "") -> None:
    """Raise :class:`InputError` when ``value`` exceeds the limit ``env``; ``detail`` says where it came from."""
    cap = limit(env)
    if not math.isfinite(value) or value > cap:
        _, unit = DEFAULTS[env]
        shown = f"{value:.6g}" if math.isfinite(value) else str(value)
        raise InputError(where, f"{detail + ': ' if detail else ''}{shown} {unit} exceeds the limit of {cap:.6g} "
                                f"that protects memory (set {env}={shown} to allow it)")
