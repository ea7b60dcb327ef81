"""Unit quaternions in the reference's (w, x, y, z) order, numpy, broadcasting over leading dims.

The HumanML3D pipeline is written against WXYZ quaternions (``common/quaternion.py``); keeping the
same order here makes the docs/facts.md formulas (e.g. ``arcsin(q.y)`` for the root rotation
velocity, §1.1) read literally. roma and scipy use XYZW: convert with :func:`to_xyzw`/:func:`from_xyzw`.
"""

from __future__ import annotations

import numpy as np

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def qnormalize(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``), shapes (..., 4)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def qinv(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion (the conjugate)."""
    return q * np.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def qrot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4)."""
    w = q[..., :1]
    u = q[..., 1:]
    uv = np.cross(u, v)
    return v + 2.0 * (w * uv + np.cross(u, uv))


def qbetween(v0: np.ndarray, v1: np.ndarray) -> np.ndarray:
    """The shortest-arc rotation taking direction ``v0`` to ``v1`` (..., 3) -> (..., 4).

    For exactly opposite directions (where the shortest arc is not unique) a half turn about an
    axis perpendicular to ``v0`` is returned instead of the reference's NaN.
    """
    v0, v1 = np.broadcast_arrays(v0, v1)
    w = np.sqrt((v0**2).sum(-1) * (v1**2).sum(-1)) + (v0 * v1).sum(-1)
    q = np.concatenate([w[..., None], np.cross(v0, v1)], axis=-1)
    norm = np.linalg.norm(q, axis=-1)
    opposite = norm < 1e-12 * np.maximum(1.0, np.sqrt((v0**2).sum(-1) * (v1**2).sum(-1)))
    if opposite.any():
        a = v0[opposite]
        # any axis perpendicular to v0: cross with the coordinate axis it is least aligned with
        helper = np.eye(3)[np.argmin(np.abs(a), axis=-1)]
        axis = np.cross(a, helper)
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        q[opposite] = np.concatenate([np.zeros((len(a), 1)), axis], axis=-1)
        norm = np.linalg.norm(q, axis=-1)
    return q / norm[..., None]


def qfix(q: np.ndarray) -> np.ndarray:
    """Flip signs along time (axis 0) so consecutive quaternions lie in the same hemisphere.

    ``q`` is (T, ..., 4); the result represents the same rotations (the reference's ``qfix``).
    """
    out = q.copy()
    if len(q) < 2:
        return out
    dots = (q[1:] * q[:-1]).sum(-1)
    flips = np.cumsum(dots < 0, axis=0) % 2
    out[1:][flips.astype(bool)] *= -1
    return out


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions -> (..., 3, 3) rotation matrices."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    ).reshape(q.shape[:-1] + (3, 3))


def quat_to_cont6d(q: np.ndarray) -> np.ndarray:
    """(..., 4) -> (..., 6): the first two columns of the rotation matrix, concatenated (§1.1)."""
    m = quat_to_matrix(q)
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def to_xyzw(q: np.ndarray) -> np.ndarray:
    """WXYZ -> XYZW (roma, scipy)."""
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def from_xyzw(q: np.ndarray) -> np.ndarray:
    """XYZW (roma, scipy) -> WXYZ."""
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)
