"""Positions in metres as Fourier features: the one code shared by the voxel ViT's patch tokens and
SceneCo's queries (paper §"Stage 2", §"Scene Representation"; docs/scene.md, "Where tokens and queries are").

For a canonical position ``p`` (metres, any number of axes) the code is, per axis ``a`` and frequency
``ω_k = 2π / λ_k``::

    code(p) = [sin(ω_1 p_a), cos(ω_1 p_a), ..., sin(ω_K p_a), cos(ω_K p_a)]_a      # (2 K · axes,)

with :data:`NUM_FREQUENCIES` wavelengths ``λ_k`` spaced geometrically from :data:`MIN_WAVELENGTH` (0.5 m,
about a cell pair of the default 24³ grid: finer than a patch) to :data:`MAX_WAVELENGTH` (16 m, longer
than the grid's 8.8 m: its phase is monotonic over the grid). A product ``code(p) · A code(p')`` of two
codes can express ``cos(ω_k (p_a − p'_a))``, a function of the offset alone, which is what lets a query at
``p`` pick the patch tokens near ``p``. These constants define the ``"metric"`` and ``"root"`` options of
:class:`~sceneadapt.scene.VoxelViTConfig` and :class:`~sceneadapt.adapters.SceneCoConfig`: a change of them
is a new option value, never an edit, or saved adapter files would change meaning.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor

NUM_FREQUENCIES = 8
MIN_WAVELENGTH = 0.5  # metres
MAX_WAVELENGTH = 16.0  # metres


def wavelengths(num: int = NUM_FREQUENCIES, lo: float = MIN_WAVELENGTH, hi: float = MAX_WAVELENGTH) -> Tensor:
    """``(num,)`` float64 wavelengths in metres, geometric from ``lo`` to ``hi``."""
    if num == 1:
        return torch.tensor([hi], dtype=torch.float64)
    return torch.logspace(math.log10(lo), math.log10(hi), num, dtype=torch.float64)


def code_dim(axes: int) -> int:
    """Width of :func:`fourier_code` for ``axes`` coordinates: ``2 · NUM_FREQUENCIES · axes``."""
    return 2 * NUM_FREQUENCIES * axes


def fourier_code(p: Tensor) -> Tensor:
    """``(..., A)`` positions in metres -> ``(..., 2 K A)`` code in ``p``'s dtype (module docstring):
    axis-major, then frequency, then (sin, cos); computed in at least float32.

    >>> c = fourier_code(torch.tensor([[0.0, 4.0]]))
    >>> c.shape, float(c[0, 1]), float(c[0, 0])
    (torch.Size([1, 32]), 1.0, 0.0)
    """
    dtype = p.dtype if p.is_floating_point() else torch.float32
    work = torch.promote_types(dtype, torch.float32)  # phases of tens of radians: never in half precision
    omega = (2 * math.pi / wavelengths()).to(device=p.device, dtype=work)  # (K,)
    phase = p.to(work)[..., None] * omega  # (..., A, K)
    code = torch.stack([torch.sin(phase), torch.cos(phase)], dim=-1)  # (..., A, K, 2)
    return code.flatten(-3).to(dtype)


def patch_centres(shape: Sequence[int], extent: Sequence[Sequence[float]], patch_size: int) -> Tensor:
    """Canonical centres in metres of the cubic patches of a grid of ``shape`` cells over ``extent``,
    ``(P, 3)`` float64 in the ViT's token order (``Conv3d`` then ``flatten``: x slowest, z fastest).

    >>> patch_centres((4, 4, 4), ((0, 4), (0, 2), (-2, 2)), 2)[:2].tolist()
    [[1.0, 0.5, -1.0], [1.0, 0.5, 1.0]]
    """
    axes = []
    for n, (lo, hi) in zip(shape, extent):
        if n % patch_size:
            raise ValueError(f"patch_size {patch_size} must divide every grid axis, got shape {list(shape)}")
        side = (hi - lo) / n * patch_size
        axes.append(lo + (torch.arange(n // patch_size, dtype=torch.float64) + 0.5) * side)
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, 3)
