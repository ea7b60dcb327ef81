"""Whole-body action families (jumps, hops, squats, lunges, kicks, punches, arm gestures, bows...)
and the registry of every family, :data:`FAMILIES` (locomotion ones included).

Feet stay planted (:func:`standing_feet`) unless the action moves them; timing comes from
keyframed curves (:func:`keyed`), counts from the clip's slots, so captions can say them."""

from __future__ import annotations

import numpy as np

from sceneadapt.datamodules.synthetic.kit import Clip, apply_overlay, arm_blend, keyed, smooth01
from sceneadapt.datamodules.synthetic.locomotion import LOCOMOTION_FAMILIES
from sceneadapt.datamodules.synthetic.skeleton_motion import (
    HANG,
    SIDES,
    UpperBody,
    assemble,
    facing,
    foot_home,
    standing_feet,
    standing_pelvis_height,
    swing_arc,
)

G = 9.81


def _stand(rng, L, T, half_width=0.10):
    """Root at the origin facing a random heading, both feet planted: (root_xz, heading, feet, upper)."""
    h = np.full(T, rng.uniform(-np.pi, np.pi))
    root = np.zeros((T, 2))
    return root, h, standing_feet(root, h, L, half_width=half_width), UpperBody(T)


def _frames(seconds: float, fps: float) -> int:
    return max(int(round(seconds * fps)) + 1, int(2.0 * fps) + 1)


def _jumps(rng, fps, L, family, count, forward=(0.0, 0.0), feet_used=(0, 1), widths=None, arms="hang"):
    """Repeated jumps: crouch, push off (heels rise about the toes), ballistic flight, land, absorb.
    forward: (min, max) distance per jump; widths: per-landing half widths (jumping jacks)."""
    flight = rng.uniform(0.28, 0.40) if widths is None else rng.uniform(0.22, 0.30)
    cycle = flight + (rng.uniform(0.55, 0.8) if widths is None else 0.35)
    lead, tail = rng.uniform(0.3, 0.7), rng.uniform(0.5, 1.0)
    T = _frames(lead + count * cycle + tail, fps)
    root, heading, feet, upper = _stand(rng, L, T)
    t = np.arange(T) / fps
    fwd = facing(heading[:1])[0]
    stand_y = standing_pelvis_height(L)
    pelvis_y = np.full(T, stand_y)
    hw = [0.10] + (list(widths) if widths is not None else [0.10] * count)
    dists = rng.uniform(*forward, size=count) if forward[1] > 0 else np.zeros(count)
    pos = np.zeros(2)
    for k in range(count):
        t0 = lead + k * cycle + (cycle - flight) * (0.7 if widths is None else 0.5)
        t1 = t0 + flight
        fl = (t >= t0) & (t < t1)
        h = 0.5 * G * (t[fl] - t0) * (t1 - t[fl])  # ballistic lift of the whole body
        new = pos + dists[k] * fwd
        s = (t[fl] - t0) / flight
        root[fl] = pos + (new - pos) * smooth01(s)[:, None]
        root[t >= t1] = new
        crouch = rng.uniform(0.10, 0.20) if widths is None else 0.06
        dip = np.exp(-0.5 * ((t - (t0 - 0.18)) / 0.09) ** 2) + np.exp(-0.5 * ((t - (t1 + 0.12)) / 0.08) ** 2)
        pelvis_y -= crouch * dip * ((t < t0) | (t >= t1))
        pelvis_y[fl] += h + 0.04
        for i in feet_used:
            side = SIDES[i]
            a, ya = foot_home(pos[None], heading[:1], side, hw[k], 0.08, L[10 + i])
            b, yb = foot_home(new[None], heading[:1], side, hw[k + 1], 0.08, L[10 + i])
            feet.toe[fl, i] = a[0] + (b[0] - a[0]) * smooth01(s)[:, None]
            feet.toe[fl, i, 1] = h
            feet.toe[t >= t1, i] = b[0]
            push = (t >= t0 - 0.12) & (t < t0)
            feet.pitch[push, i] = 0.6 * (t[push] - (t0 - 0.12)) / 0.12
            feet.pitch[fl, i] = 0.6 * (1.0 - s) + 0.3 * s * (1.0 - s)
        pos = new
    if len(feet_used) == 1:  # hop: the free foot is held up behind, knee bent
        i, free = feet_used[0], 1 - feet_used[0]
        home, _ = foot_home(root, heading, SIDES[free], 0.12, 0.08, L[10 + free])
        lift = smooth01(t / 0.35)
        feet.toe[:, free] = home - 0.12 * lift[:, None] * np.array([fwd[0], 0.0, fwd[1]])
        feet.toe[:, free, 1] = feet.toe[:, i, 1] + 0.30 * lift
        feet.pitch[:, free] = 0.7 * lift
    if arms == "jacks":  # arms up over the head while the feet are wide
        width = np.linalg.norm(feet.toe[:, 0, [0, 2]] - feet.toe[:, 1, [0, 2]], axis=-1)
        a = np.clip((width - 0.2) / (0.56 - 0.2), 0.0, 1.0)[:, None, None]
        upper.wrist = arm_blend(HANG, np.array([0.30, 0.42, 0.02]), a[..., 0])
    upper.pelvis_pitch = 0.05 + 1.2 * (stand_y - np.minimum(pelvis_y, stand_y))
    upper.spine_pitch = 0.5 * upper.pelvis_pitch
    upper.neck_pitch = -0.6 * (upper.pelvis_pitch + upper.spine_pitch)
    J = assemble(L, root, pelvis_y, heading, feet, upper)
    return Clip(family, J, dict(count=count, distance=float(dists.sum())))


def gen_jump_in_place(rng, fps, L):
    return _jumps(rng, fps, L, "jump_in_place", int(rng.integers(1, 5)))


def gen_jump_forward(rng, fps, L):
    return _jumps(rng, fps, L, "jump_forward", int(rng.integers(1, 4)), forward=(0.4, 0.9))


def gen_hop(rng, fps, L):
    i = int(rng.integers(2))
    forward = (0.0, 0.0) if rng.random() < 0.6 else (0.15, 0.35)
    clip = _jumps(rng, fps, L, "hop", int(rng.integers(2, 7)), forward=forward, feet_used=(i,))
    clip.slots["side"] = "left" if i == 0 else "right"
    return clip


def _reps(rng, fps, count, rep_s, lead=(0.3, 0.8), tail=(0.4, 1.0)):
    lead_s, tail_s = rng.uniform(*lead), rng.uniform(*tail)
    T = _frames(lead_s + count * rep_s + tail_s, fps)
    return T, [lead_s + k * rep_s for k in range(count)]


def gen_squat(rng, fps, L):
    count, rep = int(rng.integers(1, 5)), rng.uniform(1.4, 2.2)
    T, starts = _reps(rng, fps, count, rep)
    root, h, feet, upper = _stand(rng, L, T, half_width=rng.uniform(0.13, 0.18))
    depth = rng.uniform(0.30, 0.45)
    keys = [(0.0, 0.0)]
    for s in starts:
        keys += [(s, 0.0), (s + 0.45 * rep, 1.0), (s + 0.6 * rep, 1.0), (s + rep, 0.0)]
    a = keyed(T, fps, keys)
    root = root - 0.12 * a[:, None] * facing(h)
    upper.pelvis_pitch, upper.spine_pitch = 0.55 * a, 0.15 * a
    upper.neck_pitch = -0.5 * upper.pelvis_pitch
    arms_fwd = rng.random() < 0.5
    if arms_fwd:
        upper.wrist = arm_blend(HANG, np.array([0.05, -0.05, 0.48]), a[:, None])
    J = assemble(L, root, standing_pelvis_height(L) - depth * a, h, feet, upper)
    return Clip("squat", J, dict(count=count, arms_forward=arms_fwd))


def gen_lunge(rng, fps, L):
    count, rep = int(rng.integers(1, 4)), rng.uniform(2.0, 2.6)
    T, starts = _reps(rng, fps, count, rep)
    i = int(rng.integers(2))
    root, h, feet, upper = _stand(rng, L, T)
    t = np.arange(T) / fps
    fwd = facing(h[:1])[0]
    home = feet.toe[0, i].copy()
    step = rng.uniform(0.6, 0.8)
    front = home + step * np.array([fwd[0], 0.0, fwd[1]])
    a = np.zeros(T)
    for s in starts:
        out = (t >= s) & (t < s + 0.4)
        feet.toe[out, i] = swing_arc(home, front, (t[out] - s) / 0.4, 0.08)
        feet.toe[(t >= s + 0.4) & (t < s + rep - 0.4), i] = front
        back = (t >= s + rep - 0.4) & (t < s + rep)
        feet.toe[back, i] = swing_arc(front, home, (t[back] - (s + rep - 0.4)) / 0.4, 0.08)
        a = np.maximum(a, keyed(T, fps, [(s + 0.3, 0.0), (s + 0.9, 1.0), (s + rep - 0.8, 1.0), (s + rep - 0.3, 0.0)]))
        feet.pitch[:, 1 - i] = np.maximum(feet.pitch[:, 1 - i], 0.8 * a)
    root = root + 0.5 * step * a[:, None] * fwd
    upper.spine_pitch = -0.05 * a
    J = assemble(L, root, standing_pelvis_height(L) - rng.uniform(0.25, 0.35) * a, h, feet, upper)
    return Clip("lunge", J, dict(count=count, side="left" if i == 0 else "right"))


def gen_kick(rng, fps, L):
    count, rep = int(rng.integers(1, 4)), rng.uniform(1.1, 1.6)
    T, starts = _reps(rng, fps, count, rep)
    i = int(rng.integers(2))
    root, h, feet, upper = _stand(rng, L, T)
    fwd3 = np.array([facing(h[:1])[0][0], 0.0, facing(h[:1])[0][1]])
    home = feet.toe[0, i].copy()
    height = rng.uniform(0.35, 0.8)
    a = np.zeros(T)
    for s in starts:
        keys = [(s, home), (s + 0.25 * rep, home - 0.12 * fwd3 + [0, 0.22, 0]),
                (s + 0.5 * rep, home + 0.45 * fwd3 + [0, height, 0]), (s + 0.85 * rep, home), (s + rep, home)]
        seg = keyed(T, fps, keys)
        on = (np.arange(T) / fps >= s) & (np.arange(T) / fps < s + rep)
        feet.toe[on, i] = seg[on]
        a = np.maximum(a, keyed(T, fps, [(s, 0.0), (s + 0.5 * rep, 1.0), (s + rep, 0.0)]))
    feet.pitch[:, i] = 0.5 * a
    upper.pelvis_pitch = -0.15 * a
    upper.wrist = HANG + np.array([0.25, 0.2, 0.1]) * a[:, None, None]
    J = assemble(L, root, np.full(T, standing_pelvis_height(L) - 0.02), h, feet, upper)
    return Clip("kick", J, dict(count=count, side="left" if i == 0 else "right", high=height > 0.6))


def _gesture(rng, fps, L, family, count, rep, wrist_fn, half_width=0.10, upper_fn=None, slots=None):
    T, starts = _reps(rng, fps, count, rep)
    root, h, feet, upper = _stand(rng, L, T, half_width)
    t = np.arange(T) / fps
    upper.wrist = wrist_fn(t, starts, T)
    if upper_fn is not None:
        upper_fn(upper, t, starts, T)
    J = assemble(L, root, np.full(T, standing_pelvis_height(L) - 0.01), h, feet, upper)
    return Clip(family, J, dict(count=count, **(slots or {})))


def gen_punch(rng, fps, L):
    mode = str(rng.choice(["left", "right", "both"]))
    count, rep = int(rng.integers(2, 7)), rng.uniform(0.5, 0.8)
    guard, hit = np.array([-0.02, -0.12, 0.26]), np.array([-0.12, -0.02, 0.50])

    def wrist(t, starts, T):
        w = np.broadcast_to(guard, (T, 2, 3)).copy()
        for k, s in enumerate(starts):
            i = {"left": 0, "right": 1}.get(mode, k % 2)
            a = keyed(T, fps, [(s, 0.0), (s + 0.4 * rep, 1.0), (s + rep, 0.0)])[:, None]
            w[:, i] = w[:, i] * (1 - a) + hit * a
        ease = smooth01(t / 0.3)[:, None, None]
        return arm_blend(HANG, w, ease[..., 0])

    return _gesture(rng, fps, L, "punch", count, rep, wrist, slots=dict(side=mode))


def gen_wave(rng, fps, L):
    mode = str(rng.choice(["left", "right", "right", "both"]))
    count = int(rng.integers(2, 7))
    hz = rng.uniform(1.4, 2.2)

    def wrist(t, starts, T):
        w = np.broadcast_to(HANG, (T, 2, 3)).copy()
        a = keyed(T, fps, [(starts[0] - 0.3, 0.0), (starts[0], 1.0), (starts[-1] + 1 / hz, 1.0), (starts[-1] + 1 / hz + 0.4, 0.0)])
        up = np.stack([0.20 + 0.11 * np.sin(2 * np.pi * hz * (t - starts[0])), np.full(T, 0.36), np.full(T, 0.10)], -1)
        for i in ([0] if mode == "left" else [1] if mode == "right" else [0, 1]):
            w[:, i] = arm_blend(HANG, up, a)
        return w

    return _gesture(rng, fps, L, "wave", count, 1 / hz, wrist, slots=dict(side=mode))


def gen_clap(rng, fps, L):
    count, rep = int(rng.integers(3, 9)), rng.uniform(0.4, 0.6)
    apart, together = np.array([0.05, -0.2, 0.32]), np.array([-0.17, -0.18, 0.34])

    def wrist(t, starts, T):
        keys = [(0.0, HANG), (starts[0] - 0.1, apart)]
        for s in starts:
            keys += [(s + 0.5 * rep, together), (s + rep, apart)]
        keys.append((starts[-1] + rep + 0.5, HANG))
        return np.broadcast_to(keyed(T, fps, keys)[:, None], (T, 2, 3)).copy()

    return _gesture(rng, fps, L, "clap", count, rep, wrist)


def gen_raise_arms(rng, fps, L):
    where = str(rng.choice(["up", "up", "sides", "forward"]))
    which = str(rng.choice(["both", "both", "left", "right"]))
    pose = {"up": [0.07, 0.50, 0.06], "sides": [0.52, 0.03, 0.02], "forward": [0.04, 0.02, 0.52]}[where]
    hold = rng.uniform(0.6, 2.0)

    def wrist(t, starts, T):
        s = starts[0]
        a = keyed(T, fps, [(s, 0.0), (s + 0.8, 1.0), (s + 0.8 + hold, 1.0), (s + 1.6 + hold, 0.0)])
        w = np.broadcast_to(HANG, (T, 2, 3)).copy()
        for i in ([0, 1] if which == "both" else [0] if which == "left" else [1]):
            w[:, i] = arm_blend(HANG, np.array(pose), a)
        return w

    return _gesture(rng, fps, L, "raise_arms", 1, 1.6 + hold, wrist, slots=dict(where=where, side=which))


def gen_stretch(rng, fps, L):
    lean = str(rng.choice(["left", "right", "none"]))
    hold = rng.uniform(1.0, 2.5)
    up = np.array([0.05, 0.51, 0.03])

    def keys(T, s):
        return keyed(T, fps, [(s, 0.0), (s + 1.0, 1.0), (s + 1.0 + hold, 1.0), (s + 2.0 + hold, 0.0)])

    def wrist(t, starts, T):
        a = keys(T, starts[0])[:, None, None]
        return arm_blend(HANG, up, a[..., 0])

    def bend(upper, t, starts, T):
        a = keyed(T, fps, [(starts[0] + 0.8, 0.0), (starts[0] + 1.4, 1.0), (starts[0] + 0.6 + hold, 1.0), (starts[0] + 1.4 + hold, 0.0)])
        upper.spine_roll = {"left": 0.45, "right": -0.45, "none": 0.0}[lean] * a
        upper.spine_pitch = (-0.12 if lean == "none" else 0.0) * a

    return _gesture(rng, fps, L, "stretch", 1, 2.0 + hold, wrist, upper_fn=bend, slots=dict(lean=lean))


def gen_bow(rng, fps, L):
    depth = rng.uniform(0.5, 1.1)
    hold = rng.uniform(0.4, 1.5)

    def bend(upper, t, starts, T):
        s = starts[0]
        a = keyed(T, fps, [(s, 0.0), (s + 0.9, 1.0), (s + 0.9 + hold, 1.0), (s + 1.9 + hold, 0.0)])
        upper.pelvis_pitch, upper.spine_pitch = 0.45 * depth * a, 0.55 * depth * a
        upper.neck_pitch = 0.2 * a

    return _gesture(rng, fps, L, "bow", 1, 1.9 + hold, lambda t, s, T: np.broadcast_to(HANG, (T, 2, 3)).copy(),
                    upper_fn=bend, slots=dict(deep=depth > 0.85))


def gen_jumping_jacks(rng, fps, L):
    count = int(rng.integers(2, 7))
    widths = [0.28 if k % 2 == 0 else 0.10 for k in range(2 * count)]
    clip = _jumps(rng, fps, L, "jumping_jacks", 2 * count, widths=widths, arms="jacks")
    clip.slots["count"] = count
    return clip


def gen_look_around(rng, fps, L):
    count = int(rng.integers(1, 4))
    rep = rng.uniform(1.6, 2.4)

    def turn(upper, t, starts, T):
        keys = [(0.0, 0.0)]
        for s in starts:
            keys += [(s + 0.25 * rep, 0.9), (s + 0.75 * rep, -0.9)]
        keys.append((starts[-1] + rep, 0.0))
        y = keyed(T, fps, keys)
        upper.neck_yaw, upper.spine_twist = 0.7 * y, 0.4 * y

    return _gesture(rng, fps, L, "look_around", count, rep, lambda t, s, T: np.broadcast_to(HANG, (T, 2, 3)).copy(),
                    upper_fn=turn)


def gen_stand(rng, fps, L):
    overlay = str(rng.choice(["none", "hands_on_hips", "arms_out", "raise_both"]))
    T = _frames(rng.uniform(2.0, 5.0), fps)
    root, h, feet, upper = _stand(rng, L, T)
    t = np.arange(T) / fps
    upper.spine_roll = 0.03 * np.sin(2 * np.pi * t / rng.uniform(2.5, 4.0))  # a gentle weight shift
    upper.wrist = apply_overlay(upper.wrist, overlay, fps, rng)
    J = assemble(L, root, np.full(T, standing_pelvis_height(L) - 0.01), h, feet, upper)
    return Clip("stand", J, dict(overlay=overlay))


BODY_FAMILIES = {
    name[len("gen_"):]: fn for name, fn in sorted(globals().items()) if name.startswith("gen_") and callable(fn)
}
FAMILIES = dict(sorted({**LOCOMOTION_FAMILIES, **BODY_FAMILIES}.items()))
"""Every action family: name -> ``gen(rng, fps, bone_lengths) -> Clip``."""
