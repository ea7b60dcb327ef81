"""Obstacle-aware walking paths in a room's occupancy, for the scene-motion corpus.

1. :class:`ClearanceMap`: the occupancy projected over all heights onto the floor (a body can hit
   anything from the floor to the ceiling), then the Euclidean distance transform (scipy) of the
   free cells, in metres.
2. :func:`plan_path`: A* on a 10 cm lattice (8-connected) over cells with clearance >= the body
   radius, with a cost that prefers the middle of corridors; then line-of-sight shortcuts and
   Chaikin corner rounding, keeping the clearance.
3. :func:`time_path`: a speed profile along the path limited by curvature (slow in turns) and by
   acceleration (start from and stop to rest), sampled at the output fps.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np
from scipy import ndimage


@dataclass
class ClearanceMap:
    """distance (X, Z) metres from each floor cell centre to the nearest occupied column;
    origin (x, z) of cell (0, 0) and cell size."""

    distance: np.ndarray
    origin: np.ndarray
    cell: float

    @classmethod
    def from_occupancy(cls, occupancy: np.ndarray, origin_xz, spacing: float) -> "ClearanceMap":
        """occupancy (X, Y, Z) bool -> clearance of every floor cell (outside the grid is blocked)."""
        blocked = np.pad(occupancy.any(axis=1), 1, constant_values=True)
        dist = ndimage.distance_transform_edt(~blocked, sampling=spacing)[1:-1, 1:-1]
        return cls(dist, np.asarray(origin_xz, dtype=np.float64), float(spacing))

    def at(self, xz: np.ndarray) -> np.ndarray:
        """Clearance (...,) at world points (..., 2), bilinear; outside the map: 0."""
        f = (np.asarray(xz) - self.origin) / self.cell
        inside = (f >= 0).all(-1) & (f[..., 0] <= self.distance.shape[0] - 1) & (f[..., 1] <= self.distance.shape[1] - 1)
        vals = ndimage.map_coordinates(self.distance, np.moveaxis(f, -1, 0).reshape(2, -1), order=1, mode="nearest")
        return np.where(inside, vals.reshape(f.shape[:-1]), 0.0)


def _lattice(cmap: ClearanceMap, step: float):
    nx = int(cmap.distance.shape[0] * cmap.cell / step)
    nz = int(cmap.distance.shape[1] * cmap.cell / step)
    gx = cmap.origin[0] + (np.arange(nx) + 0.5) * step
    gz = cmap.origin[1] + (np.arange(nz) + 0.5) * step
    X, Z = np.meshgrid(gx, gz, indexing="ij")
    return gx, gz, cmap.at(np.stack([X, Z], -1))


def free_points(cmap: ClearanceMap, radius: float, step: float = 0.1) -> np.ndarray:
    """(M, 2) lattice points with clearance >= radius."""
    gx, gz, clear = _lattice(cmap, step)
    i, k = np.nonzero(clear >= radius)
    return np.stack([gx[i], gz[k]], -1)


def _segment_clear(cmap: ClearanceMap, a: np.ndarray, b: np.ndarray, radius: float) -> bool:
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / 0.04)))
    pts = a + (b - a) * np.linspace(0, 1, n)[:, None]
    return bool((cmap.at(pts) >= radius).all())


def plan_path(cmap: ClearanceMap, start: np.ndarray, goal: np.ndarray, radius: float,
              step: float = 0.1) -> np.ndarray | None:
    """Collision-free polyline (K, 2) from start to goal keeping ``radius`` clearance, or None."""
    gx, gz, clear = _lattice(cmap, step)
    ok = clear >= radius
    idx = lambda p: (int(np.clip(np.searchsorted(gx, p[0]) - 0.5, 0, len(gx) - 1)),  # noqa: E731
                     int(np.clip(np.searchsorted(gz, p[1]) - 0.5, 0, len(gz) - 1)))
    s, g = idx(start), idx(goal)
    if not (ok[s] and ok[g]):
        return None
    # corridor-centre preference: extra cost where clearance is below 0.8 m
    penalty = 2.0 * np.clip(0.8 - clear, 0.0, None)
    nbrs = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
            (-1, -1, 1.4142), (-1, 1, 1.4142), (1, -1, 1.4142), (1, 1, 1.4142)]
    best = {s: 0.0}
    came: dict = {}
    heap = [(0.0, s)]
    while heap:
        _, cur = heapq.heappop(heap)
        if cur == g:
            break
        for di, dk, w in nbrs:
            nxt = (cur[0] + di, cur[1] + dk)
            if not (0 <= nxt[0] < ok.shape[0] and 0 <= nxt[1] < ok.shape[1]) or not ok[nxt]:
                continue
            cost = best[cur] + w * step * (1.0 + penalty[nxt])
            if cost < best.get(nxt, np.inf):
                best[nxt], came[nxt] = cost, cur
                h = step * np.hypot(nxt[0] - g[0], nxt[1] - g[1])
                heapq.heappush(heap, (cost + h, nxt))
    if g not in came and g != s:
        return None
    cells = [g]
    while cells[-1] != s:
        cells.append(came[cells[-1]])
    pts = np.array([[gx[i], gz[k]] for i, k in reversed(cells)])
    pts[0], pts[-1] = start, goal
    # line-of-sight shortcuts (string pulling)
    out, i = [pts[0]], 0
    while i < len(pts) - 1:
        j = len(pts) - 1
        while j > i + 1 and not _segment_clear(cmap, pts[i], pts[j], radius):
            j -= 1
        out.append(pts[j])
        i = j
    path = np.array(out)
    for _ in range(3):  # Chaikin corner cutting, only where it keeps the clearance
        if len(path) < 3:
            break
        q = [path[0]]
        for a, b in zip(path[:-1], path[1:]):
            q += [0.75 * a + 0.25 * b, 0.25 * a + 0.75 * b]
        q.append(path[-1])
        cand = np.array(q)
        if all(_segment_clear(cmap, a, b, radius) for a, b in zip(cand[:-1], cand[1:])):
            path = cand
    return path


def time_path(path: np.ndarray, fps: float, v_max: float, a_lat: float = 0.9, accel: float = 0.7,
              decel: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """Sample a polyline (K, 2) at ``fps`` with a speed profile from rest to rest.

    Returns positions (T, 2) and the movement direction (T,) (yaw). Speed is capped by
    ``sqrt(a_lat / curvature)`` (people slow down in turns) and by acceleration/deceleration
    limits (they slow down before they stop)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=-1)
    s_knots = np.concatenate([[0.0], np.cumsum(seg)])
    total = s_knots[-1]
    ds = 0.02
    s = np.arange(0.0, total + ds, ds)
    s[-1] = min(s[-1], total)
    xy = np.stack([np.interp(s, s_knots, path[:, 0]), np.interp(s, s_knots, path[:, 1])], -1)
    xy = ndimage.gaussian_filter1d(xy, 6, axis=0, mode="nearest")  # round the polyline kinks
    xy[0], xy[-1] = path[0], path[-1]
    d = np.gradient(xy, axis=0)
    ang = np.unwrap(np.arctan2(d[:, 0], d[:, 1]))
    kappa = np.abs(np.gradient(ndimage.gaussian_filter1d(ang, 5, mode="nearest"))) / ds
    v = np.minimum(v_max, np.sqrt(a_lat / np.maximum(kappa, 1e-6)))
    v[0] = v[-1] = 0.0
    for i in range(1, len(v)):  # forward pass: acceleration limit
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * accel * ds))
    for i in range(len(v) - 2, -1, -1):  # backward pass: deceleration limit
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * decel * ds))
    dt = 2 * ds / np.maximum(v[1:] + v[:-1], 1e-3)
    t_knots = np.concatenate([[0.0], np.cumsum(dt)])
    t = np.arange(0.0, t_knots[-1], 1.0 / fps)
    t = np.append(t, t_knots[-1]) if t_knots[-1] - t[-1] > 0.5 / fps else t
    pos = np.stack([np.interp(t, t_knots, xy[:, 0]), np.interp(t, t_knots, xy[:, 1])], -1)
    heading = np.interp(t, t_knots, ang)
    return pos, heading
