"""Joint-name maps from common BVH skeletons to the 22 T2M joints (SMPL order, Mixamo, CMU).

A map gives, for each T2M joint, either candidate BVH joint names (the first present wins), a
point between two BVH joints (:class:`Between`), or a point on the spine (:class:`OnSpine`).
Names are compared case-insensitively, without namespace prefixes (``mixamorig:``) or
underscores, so ``mixamorig:LeftUpLeg``, ``LeftUpLeg`` and ``left_up_leg`` match alike.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Union

import numpy as np

from sceneadapt.errors import InputError
from sceneadapt.motion.skeleton import T2M_SKELETON


@dataclass(frozen=True)
class Between:
    """The point ``t`` of the way from joint ``a`` to joint ``b`` (for a joint the BVH skeleton
    places on top of another, e.g. CMU's collars sit at the chest centre)."""

    a: str
    b: str
    t: float


@dataclass(frozen=True)
class OnSpine:
    """The point at ``fraction`` of the arc length of the BVH spine polyline from the pelvis to
    the neck joint: for skeletons whose spine has a different number of joints than SMPL's three."""

    fraction: float


Spec = Union[tuple[str, ...], Between, OnSpine]

# Arc-length fractions of spine1, spine2, spine3 along the target pelvis -> neck chain.
_spine = np.cumsum(T2M_SKELETON.target_bone_lengths[[3, 6, 9, 12]])
SPINE_FRACTIONS = tuple(float(x) for x in _spine[:3] / _spine[3])


def _limbs(side: str, collar: tuple[str, ...], shoulder: tuple[str, ...], elbow: tuple[str, ...],
           wrist: tuple[str, ...] | Between, hip: tuple[str, ...], knee: tuple[str, ...],
           ankle: tuple[str, ...], foot: tuple[str, ...]) -> dict[str, Spec]:
    s = "left" if side == "Left" else "right"
    return {f"{s}_collar": collar, f"{s}_shoulder": shoulder, f"{s}_elbow": elbow, f"{s}_wrist": wrist,
            f"{s}_hip": hip, f"{s}_knee": knee, f"{s}_ankle": ankle, f"{s}_foot": foot}


def _smpl() -> dict[str, Spec]:
    m: dict[str, Spec] = {"pelvis": ("Hips",), "spine1": ("Spine",), "spine2": ("Spine1",),
                          "spine3": ("Spine2",), "neck": ("Neck",), "head": ("Head",)}
    for side in ("Left", "Right"):
        m |= _limbs(side, (f"{side}Shoulder",), (f"{side}Arm",), (f"{side}ForeArm",), (f"{side}Hand",),
                    (f"{side}UpLeg",), (f"{side}Leg",), (f"{side}Foot",), (f"{side}Toe", f"{side}ToeBase"))
    return m


def _mixamo() -> dict[str, Spec]:
    m: dict[str, Spec] = {"pelvis": ("Hips",), "neck": ("Neck",), "head": ("Head",)}
    m |= {f"spine{i + 1}": OnSpine(f) for i, f in enumerate(SPINE_FRACTIONS)}
    for side in ("Left", "Right"):
        m |= _limbs(side, (f"{side}Shoulder",), (f"{side}Arm",), (f"{side}ForeArm",), (f"{side}Hand",),
                    (f"{side}UpLeg",), (f"{side}Leg",), (f"{side}Foot",), (f"{side}ToeBase", f"{side}Toe"))
    return m


def _cmu() -> dict[str, Spec]:
    # CMU (ASF-derived) BVH: LeftHip is the femur head, lowerneck/LeftCollar have zero offsets
    # (they sit on Chest2), "Neck" is the upper neck.
    m: dict[str, Spec] = {"pelvis": ("Hips",), "neck": ("Neck", "upperneck"), "head": ("Head",)}
    m |= {f"spine{i + 1}": OnSpine(f) for i, f in enumerate(SPINE_FRACTIONS)}
    for side in ("Left", "Right"):
        m |= _limbs(side, Between(f"{side}Collar", f"{side}Shoulder", 0.5), (f"{side}Shoulder",),
                    (f"{side}Elbow",), (f"{side}Wrist",), (f"{side}Hip",), (f"{side}Knee",),
                    (f"{side}Ankle",), (f"{side}Toe", f"{side}ToeBase"))
    return m


# Tried in order. "T2M" is the SMPL joint naming itself (pelvis, left_hip, ..., as SMPL/SMPL-X
# exporters write it); "SMPL" is the 22-joint SMPL order under BVH names (Hips, LeftUpLeg, ...),
# accepted only where its three spine joints are directly chained (else Mixamo's four-joint
# spine would pass for it).
SKELETON_MAPS: dict[str, dict[str, Spec]] = {
    "T2M": {name: (name,) for name in T2M_SKELETON.names},
    "SMPL": _smpl(),
    "Mixamo": _mixamo(),
    "CMU": _cmu(),
}


def normalise_name(name: str) -> str:
    return re.sub(r"[_\s]", "", name.split(":")[-1]).lower()


def _spec_names(spec: Spec) -> tuple[str, ...]:
    if isinstance(spec, Between):
        return (spec.a, spec.b)
    return () if isinstance(spec, OnSpine) else spec


def _resolve(spec: Spec, lookup: dict[str, int]) -> int | tuple[int, int, float] | OnSpine | None:
    if isinstance(spec, OnSpine):
        return spec
    if isinstance(spec, Between):
        a, b = lookup.get(normalise_name(spec.a)), lookup.get(normalise_name(spec.b))
        return None if a is None or b is None else (a, b, spec.t)
    for cand in spec:
        if normalise_name(cand) in lookup:
            return lookup[normalise_name(cand)]
    return None


def _ancestors(j: int, parents: list[int]) -> list[int]:
    out = []
    while parents[j] >= 0:
        j = parents[j]
        out.append(j)
    return out


def map_to_t2m(
    joints: np.ndarray, names: list[str], parents: list[int], where: str | None = None
) -> tuple[np.ndarray, str]:
    """(T, J, 3) BVH joints -> (T, 22, 3) T2M joints and the name of the skeleton map used.

    Raises InputError naming the T2M joints that could not be mapped by the closest map.
    """
    lookup: dict[str, int] = {}
    for i, n in enumerate(names):
        lookup.setdefault(normalise_name(n), i)
    best: tuple[int, str, list[str]] | None = None
    for family, spec_map in SKELETON_MAPS.items():
        resolved = {t: _resolve(spec_map[t], lookup) for t in T2M_SKELETON.names}
        missing = [t for t, r in resolved.items() if r is None]
        if not missing and family == "SMPL" and not _smpl_chain_ok(resolved, parents):
            missing = ["spine chain (Spine -> Spine1 -> Spine2 -> Neck)"]
        if not missing:
            return _gather(joints, resolved, parents, where), family
        if best is None or len(missing) < best[0]:
            best = (len(missing), family, missing)
    assert best is not None
    shown = ", ".join(names[:6]) + (", ..." if len(names) > 6 else "")
    raise InputError(where, f"unknown skeleton: cannot map T2M joints {', '.join(best[2])} "
                            f"(closest known skeleton: {best[1]}; file joints: {shown})")


def _smpl_chain_ok(resolved: dict, parents: list[int]) -> bool:
    chain = [resolved[n] for n in ("pelvis", "spine1", "spine2", "spine3", "neck")]
    return all(parents[child] == parent for parent, child in zip(chain[:-1], chain[1:]))


def _gather(joints: np.ndarray, resolved: dict, parents: list[int], where: str | None) -> np.ndarray:
    out = np.zeros((joints.shape[0], len(T2M_SKELETON.names), 3))
    spine_path: list[int] | None = None
    for k, t2m_name in enumerate(T2M_SKELETON.names):
        r = resolved[t2m_name]
        if isinstance(r, OnSpine):
            if spine_path is None:
                pelvis, neck = resolved["pelvis"], resolved["neck"]
                up = _ancestors(neck, parents)
                if pelvis not in up:
                    raise InputError(where, "skeleton's neck joint does not hang from its pelvis joint")
                spine_path = [neck] + up[: up.index(pelvis) + 1]
                spine_path.reverse()
            out[:, k] = _along(joints[:, spine_path], r.fraction)
        elif isinstance(r, tuple):
            a, b, t = r
            out[:, k] = (1 - t) * joints[:, a] + t * joints[:, b]
        else:
            out[:, k] = joints[:, r]
    return out


def _along(polyline: np.ndarray, fraction: float) -> np.ndarray:
    """(T, K, 3) per-frame polylines -> (T, 3) the point at ``fraction`` of each one's arc length."""
    seg = np.linalg.norm(np.diff(polyline, axis=1), axis=-1)  # (T, K-1)
    cum = np.concatenate([np.zeros((len(seg), 1)), np.cumsum(seg, axis=1)], axis=1)
    target = fraction * cum[:, -1:]
    idx = np.clip((cum[:, 1:] < target).sum(1), 0, seg.shape[1] - 1)  # segment holding the target
    rows = np.arange(len(seg))
    start, length = cum[rows, idx], seg[rows, idx]
    t = np.where(length > 0, (target[:, 0] - start) / np.where(length > 0, length, 1), 0.0)
    return polyline[rows, idx] + t[:, None] * (polyline[rows, idx + 1] - polyline[rows, idx])
