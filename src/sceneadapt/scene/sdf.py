"""Signed distance grids from occupancy (scipy EDT) and batched trilinear queries in torch.

Sign convention: negative inside geometry, positive in free space, metres (paper §Evaluation
Metrics: ``d_{t,v}`` negative inside).

Construction (:meth:`SDFGrid.from_occupancy`): with ``D_free`` the Euclidean distance from a free
sample to the nearest occupied sample and ``D_occ`` from an occupied sample to the nearest free one
(``scipy.ndimage.distance_transform_edt`` with the per-axis spacing), the sample value is
``D_free − h/2`` in free space and ``−(D_occ − h/2)`` inside, ``h`` the mean spacing: the surface is
taken half-way between an occupied and a free sample, so trilinear interpolation crosses zero there.

Outside-the-grid policy, ``outside``:

* ``"free"`` (the default, for a scene given as a mesh): space beyond the grid is free. The EDT sees
  one free layer around the grid (an object cut by the grid edge has its boundary there), and a query
  point outside the sample box gets ``sqrt(dist_to_box² + max(sdf(clamped point), 0)²)``: positive,
  growing with the distance, and equal to the in-grid value on the box face where that value is
  non-negative.
* ``"solid"`` (TRUMANS ``Scene/`` grids: its own loader treats out-of-bounds cells as occupied, so a
  room is closed): space beyond the grid's **x and z faces** is solid. The EDT sees an occupied layer
  there, so depth keeps growing into the boundary, and a query point beyond those faces gets
  ``sdf(clamped point) − dist_to_box_xz``: negative and deepening with the distance, continuous on the
  face (where the surface lies half a sample beyond the last one). Below and above the grid stays free
  in both policies.

For TRUMANS grids (y ∈ [0, 2] m) everything under the floor is free: a foot below y = 0 is not a scene
collision (floor contact is judged by the foot metrics), and the depth of a point inside an object
standing on the floor is at most its height above y = 0 plus half a voxel.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage

from sceneadapt.scene.voxel import GridLayout, OccupancyGrid

OUTSIDE_POLICIES = ("free", "solid")
COLLISION_DELTA = 0.02  # m: a joint deeper than this counts as colliding (paper "Evaluation Metrics", δ = 2 cm)


@dataclass
class SDFGrid:
    """Signed distance samples on a regular grid, axis order (x, y, z).

    Attributes:
        values: ``(X, Y, Z)`` float32 tensor, metres, negative inside.
        origin: ``(3,)`` float64 tensor, world position of sample ``(0, 0, 0)``.
        spacing: ``(3,)`` float64 tensor, sample spacing per axis.
    """

    values: torch.Tensor
    origin: torch.Tensor
    spacing: torch.Tensor
    outside: str = "free"  # "free" | "solid" (beyond the x/z faces), module docstring

    def __post_init__(self) -> None:
        if self.outside not in OUTSIDE_POLICIES:
            raise ValueError(f"outside must be one of {OUTSIDE_POLICIES}, got {self.outside!r}")

    @classmethod
    def from_occupancy(cls, grid: OccupancyGrid, outside: str = "free") -> "SDFGrid":
        """EDT signed distance of an :class:`OccupancyGrid` under the ``outside`` policy (module docstring)."""
        if outside not in OUTSIDE_POLICIES:
            raise ValueError(f"outside must be one of {OUTSIDE_POLICIES}, got {outside!r}")
        occ = np.pad(grid.occupancy, 1, constant_values=False)
        if outside == "solid":  # an occupied layer beyond the x and z faces; floor and ceiling stay free
            occ[0], occ[-1], occ[:, :, 0], occ[:, :, -1] = True, True, True, True
            occ[:, 0], occ[:, -1] = False, False
        spacing = grid.spacing
        half = 0.5 * float(spacing.mean())
        if not occ.any():
            # No geometry: every sample is far from everything; a finite large value keeps the
            # trilinear arithmetic free of inf * 0.
            diag = float(np.linalg.norm(np.asarray(grid.shape) * spacing))
            values = np.full(grid.shape, diag, dtype=np.float32)
        else:
            # scipy's EDT releases the GIL: the two transforms run side by side (1.8x on 2 cores)
            with ThreadPoolExecutor(2) as pool:
                d_free, d_occ = pool.map(lambda m: ndimage.distance_transform_edt(m, sampling=spacing), (~occ, occ))
            values = np.where(occ, -(d_occ - half), d_free - half)[1:-1, 1:-1, 1:-1].astype(np.float32)
        return cls(
            torch.from_numpy(np.ascontiguousarray(values)),
            torch.as_tensor(grid.origin, dtype=torch.float64),
            torch.as_tensor(grid.spacing, dtype=torch.float64),
            outside,
        )

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.values.shape)

    @property
    def device(self) -> torch.device:
        return self.values.device

    @property
    def layout(self) -> GridLayout:
        return GridLayout(tuple(self.origin.tolist()), tuple(self.spacing.tolist()), self.shape)

    def to(self, device: torch.device | str) -> "SDFGrid":
        """A copy whose tensors live on ``device`` (origin/spacing stay float64)."""
        return SDFGrid(self.values.to(device), self.origin.to(device), self.spacing.to(device), self.outside)

    def __getstate__(self) -> dict:
        # Workers / DDP pickling: send the values once, not the cached permuted copy as well.
        return {k: v for k, v in self.__dict__.items() if k != "_vol"}

    def _volume(self) -> torch.Tensor:
        """``values`` as a ``(1, 1, Z, Y, X)`` volume: grid_sample's (D, H, W) order then takes
        coordinates in (x, y, z) order, so query points need no reordering. Cached; ``values`` is
        treated as read-only once queried."""
        vol = self.__dict__.get("_vol")
        # a copy made under inference mode cannot be saved for a backward pass (a loss on the query points)
        stale = vol is not None and vol.is_inference() and not torch.is_inference_mode_enabled()
        if vol is None or stale or vol.device != self.values.device or vol.dtype != self.values.dtype:
            vol = self.values.permute(2, 1, 0).clone(memory_format=torch.contiguous_format)[None, None]
            self.__dict__["_vol"] = vol
        return vol

    def query(self, points: torch.Tensor) -> torch.Tensor:
        """Trilinear signed distance at ``points (..., 3)`` (world metres) -> ``(...)``.

        Runs on the grid's device; differentiable in ``points``. Points outside the grid follow
        the free-space policy of the module docstring. Output dtype: float32 (or the points' dtype
        if that is float64).

        Gradient (what autograd returns; tests/test_sdf_grad.py checks it against finite differences):
        inside a cell, the trilinear interpolant's; on a face between two cells, where the interpolant
        has a kink, the one-sided slope of the cell on the upper side along that axis (grid_sample's
        floor index); on the grid's outer faces the slope along that axis is zero (the border clamp's);
        beyond the grid, the clamped coordinate has no slope of its own, so along the
        outward axis the gradient is the distance-to-box term's (``"free"``: ``gap / d`` outward, plus
        ``max(sdf, 0) / d`` times the face's tangential slope; ``"solid"``: minus the unit outward x/z
        direction, plus the face's tangential slope) and it is finite everywhere.
        """
        if points.shape[-1] != 3:
            raise ValueError(f"points must have shape (..., 3), got {tuple(points.shape)}")
        lead = points.shape[:-1]
        dtype = torch.float64 if points.dtype == torch.float64 else torch.float32
        p = points.reshape(-1, 3).to(device=self.values.device, dtype=dtype)
        n = torch.tensor(self.shape, dtype=torch.float64, device=p.device)
        # Normalised coordinate in one fused op: -1 / +1 = first / last sample (align_corners=True).
        scale = 2.0 / (self.spacing * torch.clamp(n - 1, min=1.0))
        shift = -1.0 - self.origin * scale
        g = torch.addcmul(shift.to(dtype), p, scale.to(dtype))
        vals = F.grid_sample(
            self._volume(), g.to(self.values.dtype).view(1, 1, 1, -1, 3), mode="bilinear", padding_mode="border", align_corners=True
        )
        d = vals.view(-1).to(dtype)
        beyond = g.abs() > 1.0  # (N, 3); the common all-inside case costs one test
        if bool(beyond.any()):
            outside = torch.nonzero(beyond.any(dim=-1)).squeeze(-1)
            # border padding returned the value at the clamped point; add the distance to the box.
            go = g[outside]
            over = (go - go.clamp(-1.0, 1.0)) / scale.to(dtype)  # (M, 3) metres beyond each face
            do = d[outside]
            if self.outside == "solid":  # beyond the x/z faces: deeper into the solid boundary
                do = do - torch.linalg.vector_norm(over[:, [0, 2]], dim=-1)
                over = over[:, 1:2]
            gap = torch.linalg.vector_norm(over, dim=-1)
            # the unused branch of the where is kept away from sqrt(0), whose infinite slope would turn the
            # gradient of the used one into NaN
            square = torch.where(gap > 0, gap**2 + torch.clamp(do, min=0.0) ** 2, torch.ones_like(gap))
            d = d.index_put((outside,), torch.where(gap > 0, torch.sqrt(square), do))
        return d.reshape(lead)


def penetration_loss(joints: torch.Tensor, sdfs: Sequence[SDFGrid], lengths: torch.Tensor | Sequence[int],
                     margin: float = 0.0) -> torch.Tensor:
    """``(B,)`` scene penetration of ``joints (B, T, 22, 3)`` (world metres), sample ``b`` against ``sdfs[b]``:
    ``relu(margin − sdf)`` at every joint (DART's form, read by trilinear interpolation, so it is
    differentiable in the joints), summed over the joints and averaged over the first ``lengths[b]`` frames."""
    out = []
    for b, sdf in enumerate(sdfs):
        n = int(lengths[b])
        depth = torch.relu(margin - sdf.query(joints[b, :n]))  # (n, 22)
        out.append(depth.sum(-1).mean().to(joints.device))
    return torch.stack(out)
