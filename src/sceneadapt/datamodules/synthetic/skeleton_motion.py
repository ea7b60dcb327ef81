"""Kinematic body on the T2M skeleton (docs/facts.md §1.2): 22 joints, Y-up, metres, facing +Z at
yaw 0, +X is the body's left; a positive yaw turns the body to its left (counter-clockwise seen
from above).

A clip is built without physics, in four layers:

1. a root trajectory (pelvis x/z per frame) and a facing heading;
2. feet (:class:`Feet`): toe position, yaw and heel-raise pitch per foot. :func:`gait_feet` advances
   a gait phase with speed and turn rate, holds it in double support while the body stands, plants
   the toe at one fixed world point for each stance interval (so joints 10/11 cannot slide: foot
   skating is zero by construction, docs/facts.md §6) and lifts the toe above the skating
   metric's 5 cm contact height before it moves fast;
3. legs by analytic two-bone IK from the hip to the ankle (knee pole = forward), with the pelvis
   lowered wherever a nearly straight stance leg could not reach its planted foot;
4. spine, neck and head by local rotations (:class:`UpperBody`), arms by two-bone IK to wrist
   targets given in the chest frame (elbow pole backwards/outwards), then FK on the target bone
   lengths. Knees and elbows only bend the natural way and never hyper-extend (reach is clamped).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# joint indices of the T2M skeleton (docs/facts.md §1.2)
(PELVIS, L_HIP, R_HIP, SPINE1, L_KNEE, R_KNEE, SPINE2, L_ANKLE, R_ANKLE, SPINE3, L_FOOT, R_FOOT,
 NECK, L_COLLAR, R_COLLAR, HEAD, L_SHOULDER, R_SHOULDER, L_ELBOW, R_ELBOW, L_WRIST, R_WRIST) = range(22)
HIPS, KNEES, ANKLES, TOES = (L_HIP, R_HIP), (L_KNEE, R_KNEE), (L_ANKLE, R_ANKLE), (L_FOOT, R_FOOT)
SIDES = (1.0, -1.0)  # left, right: sign of the body-lateral (+X) axis

# Rest-pose bone directions (unit after normalising) for the bones not placed by IK; the lengths
# come from the target skeleton, so features_from_joints' re-skeletonisation changes nothing.
_REST_DIR = {
    L_HIP: (0.78, -0.62, 0.05), R_HIP: (-0.78, -0.62, 0.05),
    SPINE1: (0.0, 0.94, -0.34), SPINE2: (0.0, 0.95, 0.30), SPINE3: (0.0, 0.80, 0.60),
    NECK: (0.0, 0.97, 0.22), HEAD: (0.0, 0.85, 0.53),
    L_COLLAR: (0.45, 0.88, 0.12), R_COLLAR: (-0.45, 0.88, 0.12),
    L_SHOULDER: (0.97, -0.10, 0.20), R_SHOULDER: (-0.97, -0.10, 0.20),
}
_FOOT_DIR = np.array([0.0, -0.38, 0.925])  # ankle -> toe with the sole flat, before the foot's yaw


def target_bone_lengths() -> np.ndarray:
    """(22,) bone length of each joint to its parent on the target skeleton (0 for the pelvis)."""
    from sceneadapt.motion import T2M_SKELETON

    return np.asarray(T2M_SKELETON.target_bone_lengths, dtype=np.float64)


def rot_x(a: np.ndarray) -> np.ndarray:
    """(T,) angles -> (T, 3, 3); positive pitches +Y towards +Z (a forward lean)."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(np.shape(a) + (3, 3))
    R[..., 0, 0] = 1.0
    R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2] = c, -s, s, c
    return R


def rot_y(a: np.ndarray) -> np.ndarray:
    """(T,) yaw -> (T, 3, 3); maps +Z to (sin a, 0, cos a), so positive yaw turns to the left (+X)."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(np.shape(a) + (3, 3))
    R[..., 1, 1] = 1.0
    R[..., 0, 0], R[..., 0, 2], R[..., 2, 0], R[..., 2, 2] = c, s, -s, c
    return R


def rot_z(a: np.ndarray) -> np.ndarray:
    """(T,) roll -> (T, 3, 3); positive rolls +Y towards -X (a lean to the body's right)."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(np.shape(a) + (3, 3))
    R[..., 2, 2] = 1.0
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
    return R


def apply(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(T, 3, 3) @ (T, 3) or (3,) -> (T, 3)."""
    return np.einsum("tij,tj->ti", R, np.broadcast_to(v, R.shape[:-1]))


def facing(heading: np.ndarray) -> np.ndarray:
    """(T,) yaw -> (T, 2) unit forward direction in (x, z)."""
    return np.stack([np.sin(heading), np.cos(heading)], -1)


def two_bone_ik(root: np.ndarray, target: np.ndarray, l1: float, l2: float, pole: np.ndarray,
                max_reach: float = 0.999) -> tuple[np.ndarray, np.ndarray]:
    """Analytic two-bone IK. root/target/pole (T, 3) -> (mid (T, 3), end (T, 3)).

    The chain bends towards ``pole``; the end is clamped to ``max_reach * (l1 + l2)`` along the
    root->target line, so the middle joint never hyper-extends. Bone lengths are exact.
    """
    d = target - root
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / np.maximum(dist, 1e-9)
    dc = np.clip(dist, abs(l1 - l2) + 1e-4, (l1 + l2) * max_reach)
    cos_a = np.clip((l1 * l1 + dc * dc - l2 * l2) / (2.0 * l1 * dc), -1.0, 1.0)
    n = pole - np.sum(pole * u, -1, keepdims=True) * u
    n_len = np.linalg.norm(n, axis=-1, keepdims=True)
    fallback = np.cross(u, np.array([1.0, 0.0, 0.0]))  # pole parallel to the chain: any normal
    n = np.where(n_len > 1e-6, n / np.maximum(n_len, 1e-9), fallback / np.maximum(
        np.linalg.norm(fallback, axis=-1, keepdims=True), 1e-9))
    mid = root + l1 * (cos_a * u + np.sqrt(1.0 - cos_a ** 2) * n)
    return mid, root + u * dc


@dataclass
class Feet:
    """Per-frame foot state. toe (T, 2, 3) world, yaw (T, 2), pitch (T, 2) heel raise about the toe
    (rad, positive lifts the heel); index 0 = left, 1 = right. ``phase`` (T,) is the gait phase
    (cycles) for arm swing and pelvis bob; zeros for non-gait motions."""

    toe: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    phase: np.ndarray

    def ankle(self, foot_len: np.ndarray) -> np.ndarray:
        """(T, 2, 3) ankle positions implied by toe, yaw and heel raise."""
        out = np.empty_like(self.toe)
        for i in range(2):
            R = rot_y(self.yaw[:, i]) @ rot_x(self.pitch[:, i])
            out[:, i] = self.toe[:, i] - foot_len[i] * apply(R, _FOOT_DIR / np.linalg.norm(_FOOT_DIR))
        return out


@dataclass
class Gait:
    """Gait parameters. cycle_hz: stride cycles/s (scalar or (T,)); swing: fraction of a cycle
    each foot swings (< 0.5 walking: double support; > 0.5 running: flight)."""

    cycle_hz: float | np.ndarray = 0.95
    swing: float = 0.4
    lift: float = 0.10
    half_width: float = 0.10
    toe_out: float = 0.08
    heel_raise: float = 0.5
    always_step: bool = False  # step even while the root stands (marching / jogging in place)


def _smooth01(s: np.ndarray) -> np.ndarray:
    return s * s * (3.0 - 2.0 * s)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def foot_home(root_xz: np.ndarray, heading: np.ndarray, side: float, half_width: float,
              toe_out: float, foot_len: float) -> tuple[np.ndarray, np.ndarray]:
    """Where a flat foot stands under the hip: toe (T, 3) on the floor and its yaw (T,)."""
    fwd = facing(heading)
    left = np.stack([fwd[:, 1], -fwd[:, 0]], -1)  # +90 deg yaw of forward, i.e. the body's left
    yaw = heading + side * toe_out
    flat = _FOOT_DIR[[0, 2]] / np.linalg.norm(_FOOT_DIR) * foot_len
    toe_xz = root_xz + side * half_width * left + flat[1] * facing(yaw)
    return np.concatenate([toe_xz[:, :1], np.zeros((len(root_xz), 1)), toe_xz[:, 1:]], -1), yaw


def standing_feet(root_xz: np.ndarray, heading: np.ndarray, lengths: np.ndarray,
                  half_width: float = 0.10, toe_out: float = 0.08) -> Feet:
    """Both feet flat under the hips, fixed at the pose of frame 0 (no stepping)."""
    T = len(root_xz)
    toe, yaw = np.zeros((T, 2, 3)), np.zeros((T, 2))
    for i, side in enumerate(SIDES):
        t0, y0 = foot_home(root_xz[:1], heading[:1], side, half_width, toe_out, lengths[TOES[i]])
        toe[:, i], yaw[:, i] = t0[0], y0[0]
    return Feet(toe, yaw, np.zeros((T, 2)), np.zeros(T))


def swing_arc(start: np.ndarray, end: np.ndarray, s: np.ndarray, lift: float) -> np.ndarray:
    """Toe path (n, 3) from start to end (3,) for progress s (n,) in [0, 1]: horizontal smoothstep
    (slow off the floor), height lift * sqrt(sin(pi s)) so the toe clears 5 cm early (§6)."""
    w = _smooth01(s)[:, None]
    p = start + (end - start) * w
    p[:, 1] += lift * np.sqrt(np.clip(np.sin(np.pi * s), 0.0, 1.0))
    return p


def gait_feet(root_xz: np.ndarray, heading: np.ndarray, fps: float, lengths: np.ndarray,
              gait: Gait, start_phase: float | None = None) -> Feet:
    """Footsteps for a root trajectory. root_xz (T, 2), heading (T,) -> :class:`Feet`.

    The phase advances at ``cycle_hz`` while the root moves or turns (looking 0.25 s ahead so the
    first step starts with the body) and holds in double support while it stands. Each stance
    interval plants the toe where the foot would stand under the hip at the interval's middle;
    each swing interval arcs between consecutive plants.
    """
    T = len(root_xz)
    s_frac = gait.swing
    hz = np.broadcast_to(np.asarray(gait.cycle_hz, dtype=np.float64), (T,))
    speed = np.linalg.norm(np.gradient(root_xz, axis=0), axis=-1) * fps
    turn = np.abs(np.gradient(np.unwrap(heading))) * fps
    moving = (speed > 0.06) | (turn > 0.35) | gait.always_step
    look = max(1, int(round(0.25 * fps)))
    csum = np.concatenate([[0], np.cumsum(moving)])
    ahead = (csum[np.minimum(np.arange(T) + look + 1, T)] - csum[np.arange(T)]) > 0

    def swinging(p: float) -> tuple[bool, bool]:
        return (p % 1.0) < s_frac, ((p - 0.5) % 1.0) < s_frac

    phase = np.empty(T)
    p = s_frac + 0.02 if start_phase is None else start_phase  # just after left landing
    for t in range(T):
        phase[t] = p
        if ahead[t] or any(swinging(p)) or s_frac > 0.5:
            p += hz[t] / fps
    swing = np.stack([(phase % 1.0) < s_frac, ((phase - 0.5) % 1.0) < s_frac], -1)

    toe, yaw, pitch = np.zeros((T, 2, 3)), np.zeros((T, 2)), np.zeros((T, 2))
    rise_n = max(1, int(round(0.15 * fps)))
    for i, side in enumerate(SIDES):
        home, home_yaw = foot_home(root_xz, heading, side, gait.half_width, gait.toe_out,
                                   lengths[TOES[i]])
        st = ~swing[:, i]
        edges = np.flatnonzero(np.diff(np.concatenate([[0], st.astype(np.int8), [0]])))
        runs = list(zip(edges[::2], edges[1::2]))  # stance [a, b)
        plants = []
        for a, b in runs:
            m = (a + b - 1) // 2
            toe[a:b, i], yaw[a:b, i] = home[m], home_yaw[m]
            plants.append((a, b, home[m], home_yaw[m]))
            if b < T:  # heel rises about the planted toe before the foot lifts
                n = min(rise_n, max(1, int(0.35 * (b - a))))
                pitch[b - n:b, i] = gait.heel_raise * np.linspace(1.0 / n, 1.0, n)
        # swing intervals between plants (or at the clip's ends)
        sw_edges = np.flatnonzero(np.diff(np.concatenate([[0], swing[:, i].astype(np.int8), [0]])))
        for a, b in zip(sw_edges[::2], sw_edges[1::2]):
            prev = next((pl for pl in reversed(plants) if pl[1] <= a), None)
            nxt = next((pl for pl in plants if pl[0] >= b), None)
            start = prev[2] if prev is not None else (nxt[2] if nxt is not None else home[a])
            end = nxt[2] if nxt is not None else home[b - 1]
            y0 = prev[3] if prev is not None else (nxt[3] if nxt is not None else home_yaw[a])
            y1 = nxt[3] if nxt is not None else home_yaw[b - 1]
            s = ((phase[a:b] - (0.0 if i == 0 else 0.5)) % 1.0) / s_frac
            toe[a:b, i] = swing_arc(start, end, s, gait.lift)
            yaw[a:b, i] = y0 + _wrap(y1 - y0) * _smooth01(s)
            pitch[a:b, i] = (gait.heel_raise if prev is not None else 0.0) * np.clip(1.0 - s / 0.6, 0, 1) ** 2
    return Feet(toe, yaw, pitch, phase)


@dataclass
class UpperBody:
    """Upper-body controls, all (T,) radians unless noted. wrist (T, 2, 3): wrist targets relative
    to each shoulder in the chest frame with x mirrored per side (+x = outwards); None -> hanging."""

    T: int
    pelvis_yaw: np.ndarray = None
    pelvis_pitch: np.ndarray = None
    pelvis_roll: np.ndarray = None
    spine_pitch: np.ndarray = None
    spine_roll: np.ndarray = None   # positive bends to the body's left
    spine_twist: np.ndarray = None  # positive turns the chest to the left
    neck_pitch: np.ndarray = None
    neck_yaw: np.ndarray = None
    wrist: np.ndarray = field(default=None)

    def __post_init__(self) -> None:
        for name in ("pelvis_yaw", "pelvis_pitch", "pelvis_roll", "spine_pitch", "spine_roll",
                     "spine_twist", "neck_pitch", "neck_yaw"):
            if getattr(self, name) is None:
                setattr(self, name, np.zeros(self.T))
        if self.wrist is None:
            self.wrist = np.broadcast_to(HANG, (self.T, 2, 3)).copy()


HANG = np.array([0.06, -0.50, 0.03])  # relaxed arm, wrist beside the thigh


def standing_pelvis_height(lengths: np.ndarray, knee_reach: float = 0.97) -> float:
    """Pelvis height over the floor for a flat-footed stance with nearly straight legs."""
    ankle_y = -lengths[L_FOOT] * _FOOT_DIR[1] / np.linalg.norm(_FOOT_DIR)
    hip_drop = -lengths[L_HIP] * _REST_DIR[L_HIP][1] / np.linalg.norm(_REST_DIR[L_HIP])
    return float(ankle_y + knee_reach * (lengths[L_KNEE] + lengths[L_ANKLE]) + hip_drop)


def assemble(lengths: np.ndarray, root_xz: np.ndarray, pelvis_y: np.ndarray, heading: np.ndarray,
             feet: Feet, upper: UpperBody, stance_reach: float = 0.995) -> np.ndarray:
    """All 22 joints (T, 22, 3) from the controls.

    The pelvis follows ``pelvis_y`` except where a leg whose toe is on the floor (< 6 cm) could not
    reach its ankle with ``stance_reach`` of its length: there it is lowered (then lightly
    smoothed), which is also what gives walking its natural double-support dip.
    """
    from scipy.ndimage import gaussian_filter1d

    T = len(root_xz)
    off = {j: lengths[j] * np.asarray(d) / np.linalg.norm(d) for j, d in _REST_DIR.items()}
    R_p = rot_y(heading + upper.pelvis_yaw) @ rot_x(upper.pelvis_pitch) @ rot_z(-upper.pelvis_roll)
    ankle = feet.ankle(lengths[[L_FOOT, R_FOOT]])
    legs = [(lengths[L_KNEE], lengths[L_ANKLE]), (lengths[R_KNEE], lengths[R_ANKLE])]
    limit = np.full(T, np.inf)
    for i in range(2):
        hip_off = apply(R_p, off[HIPS[i]])
        d_h = np.linalg.norm(root_xz + hip_off[:, [0, 2]] - ankle[:, i, [0, 2]], axis=-1)
        r = stance_reach * sum(legs[i])
        lim = ankle[:, i, 1] - hip_off[:, 1] + np.sqrt(np.maximum(r * r - d_h * d_h, 1e-6))
        grounded = feet.toe[:, i, 1] < 0.06
        limit = np.where(grounded, np.minimum(limit, lim), limit)
    y = np.minimum(pelvis_y, limit)
    y = np.minimum(gaussian_filter1d(y, 1.0, mode="nearest"), limit)
    J = np.zeros((T, 22, 3))
    J[:, PELVIS] = np.stack([root_xz[:, 0], y, root_xz[:, 1]], -1)

    fwd_body = apply(R_p, np.array([0.0, 0.0, 1.0]))
    for i in range(2):
        J[:, HIPS[i]] = J[:, PELVIS] + apply(R_p, off[HIPS[i]])
        fwd_foot = apply(rot_y(feet.yaw[:, i]), np.array([0.0, 0.0, 1.0]))
        knee, ank = two_bone_ik(J[:, HIPS[i]], ankle[:, i], *legs[i], pole=fwd_foot + fwd_body)
        J[:, KNEES[i]], J[:, ANKLES[i]] = knee, ank
        J[:, TOES[i]] = feet.toe[:, i] + (ank - ankle[:, i])  # a clamped leg carries its foot rigidly

    # spine chain by local rotations, split over the three spine joints (FK)
    G, parent = R_p, PELVIS
    for j, w in ((SPINE1, 0.3), (SPINE2, 0.35), (SPINE3, 0.35)):
        J[:, j] = J[:, parent] + apply(G, off[j])
        G = G @ rot_y(w * upper.spine_twist) @ rot_x(w * upper.spine_pitch) @ rot_z(-w * upper.spine_roll)
        parent = j
    chest = G
    J[:, NECK] = J[:, SPINE3] + apply(chest, off[NECK])
    G_neck = chest @ rot_y(upper.neck_yaw) @ rot_x(upper.neck_pitch)
    J[:, HEAD] = J[:, NECK] + apply(G_neck, off[HEAD])

    wrist = np.broadcast_to(upper.wrist, (T, 2, 3))
    arms = ((L_COLLAR, L_SHOULDER, L_ELBOW, L_WRIST), (R_COLLAR, R_SHOULDER, R_ELBOW, R_WRIST))
    for i, (c, s, e, w) in enumerate(arms):
        side = SIDES[i]
        J[:, c] = J[:, SPINE3] + apply(chest, off[c])
        J[:, s] = J[:, c] + apply(chest, off[s])
        local = wrist[:, i] * np.array([side, 1.0, 1.0])
        target = J[:, s] + apply(chest, local)
        pole = apply(chest, np.array([0.45 * side, -0.25, -0.85]))
        J[:, e], J[:, w] = two_bone_ik(J[:, s], target, lengths[e], lengths[w], pole, max_reach=0.995)
    return J
