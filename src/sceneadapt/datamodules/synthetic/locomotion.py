"""Locomotion families: a speed profile and a movement/facing direction per frame, then
:func:`~sceneadapt.datamodules.synthetic.kit.locomote`. Each ``gen_<family>(rng, fps, L)`` returns
a :class:`~sceneadapt.datamodules.synthetic.kit.Clip` whose slots fill its caption templates.
Straight walks, runs and circles are here on purpose: placed in a room they run into furniture and
walls, which is what Stage 2's scene adapters must learn to avoid. Clips that keep moving are as long
as a capture stage allows (:data:`~sceneadapt.datamodules.synthetic.kit.STAGE_TRAVEL`)."""

from __future__ import annotations

import numpy as np

from sceneadapt.datamodules.synthetic.kit import Clip, clip_frames, integrate_path, keyed, locomote, speed_profile
from sceneadapt.datamodules.synthetic.skeleton_motion import Gait

WALK = dict(swing=0.40, lift=0.10)
JOG = dict(swing=0.56, lift=0.14)
RUN = dict(swing=0.64, lift=0.20)


def _cycle_hz(speed: float) -> float:
    """Stride cycles per second for a walking/running speed (cadence grows with speed)."""
    return float(np.clip(0.62 + 0.24 * speed, 0.8, 1.55))


def _overlay(rng: np.random.Generator, p: float = 0.3) -> str:
    if rng.random() > p:
        return "none"
    return str(rng.choice(["wave_left", "wave_right", "raise_both", "hands_on_hips", "arms_out"]))


def _speed_word(v: float, slow: float, fast: float) -> str:
    return "slow" if v < slow else ("fast" if v > fast else "normal")


def _straight(rng, fps, L, family, v_lo, v_hi, gait_kw, offset=0.0, p_overlay=0.3, slow=None, fast=None):
    v = rng.uniform(v_lo, v_hi)
    T = clip_frames(rng, fps, speed=v)
    start_standing = rng.random() < 0.25
    keys = [(0.0, 0.0), (0.8, v)] if start_standing else [(0.0, v)]
    speed = speed_profile(T, fps, keys + [(T / fps, v)])
    direction = rng.uniform(-np.pi, np.pi) + np.cumsum(rng.normal(0, 0.004, T))  # slight wander
    root = integrate_path(speed, direction, fps)
    overlay = _overlay(rng, p_overlay)
    gait = Gait(cycle_hz=_cycle_hz(v), half_width=0.13 if abs(offset) == np.pi / 2 else 0.10, **gait_kw)
    J = locomote(L, fps, root, direction + offset, gait, rng, overlay)
    dist = float(np.linalg.norm(root[-1] - root[0]))
    slots = dict(speed=_speed_word(v, slow or v_lo + 0.3 * (v_hi - v_lo), fast or v_hi - 0.3 * (v_hi - v_lo)),
                 distance=dist, overlay=overlay, start_standing=start_standing)
    return Clip(family, J, slots, locomotion=True)


def gen_walk(rng, fps, L):
    return _straight(rng, fps, L, "walk", 0.9, 1.7, WALK)


def gen_jog(rng, fps, L):
    return _straight(rng, fps, L, "jog", 1.9, 2.7, JOG, p_overlay=0.1)


def gen_run(rng, fps, L):
    return _straight(rng, fps, L, "run", 2.9, 3.9, RUN, p_overlay=0.05)


def gen_walk_backwards(rng, fps, L):
    return _straight(rng, fps, L, "walk_backwards", 0.5, 1.0, dict(WALK, heel_raise=0.2), offset=np.pi)


def gen_sidestep_left(rng, fps, L):
    return _straight(rng, fps, L, "sidestep_left", 0.3, 0.55, dict(WALK, swing=0.38, heel_raise=0.2),
                     offset=-np.pi / 2, p_overlay=0.15)


def gen_sidestep_right(rng, fps, L):
    return _straight(rng, fps, L, "sidestep_right", 0.3, 0.55, dict(WALK, swing=0.38, heel_raise=0.2),
                     offset=np.pi / 2, p_overlay=0.15)


def gen_crouch_walk(rng, fps, L):
    v = rng.uniform(0.4, 0.8)
    T = clip_frames(rng, fps, 3.0, 9.8, speed=v)
    speed = speed_profile(T, fps, [(0.0, v), (T / fps, v)])
    direction = np.full(T, rng.uniform(-np.pi, np.pi))
    root = integrate_path(speed, direction, fps)
    J = locomote(L, fps, root, direction, Gait(cycle_hz=0.75, **WALK), rng, pelvis_drop=rng.uniform(0.16, 0.24))
    return Clip("crouch_walk", J, dict(distance=float(v * T / fps)), locomotion=True)


def _turn_in_place(rng, fps, L, family, sign, angle_deg, turn_rate):
    angle = np.deg2rad(angle_deg) * sign
    t_before, t_turn = rng.uniform(0.4, 1.2), abs(angle) / turn_rate
    T = max(int(round((t_before + t_turn + rng.uniform(0.6, 1.5)) * fps)) + 1, int(2.0 * fps) + 1)
    h0 = rng.uniform(-np.pi, np.pi)
    heading = keyed(T, fps, [(0.0, h0), (t_before, h0), (t_before + t_turn, h0 + angle), (T / fps, h0 + angle)])
    root = np.zeros((T, 2))
    J = locomote(L, fps, root, heading, Gait(cycle_hz=1.05, swing=0.38, lift=0.07, heel_raise=0.2), rng,
                 _overlay(rng, 0.15))
    return Clip(family, J, dict(angle=int(angle_deg)), locomotion=True)


def gen_turn_left(rng, fps, L):
    return _turn_in_place(rng, fps, L, "turn_left", 1.0, int(rng.choice([90, 90, 180, 135])), rng.uniform(1.4, 2.4))


def gen_turn_right(rng, fps, L):
    return _turn_in_place(rng, fps, L, "turn_right", -1.0, int(rng.choice([90, 90, 180, 135])), rng.uniform(1.4, 2.4))


def gen_spin(rng, fps, L):
    turns = int(rng.choice([1, 1, 2]))
    sign = float(rng.choice([1.0, -1.0]))
    clip = _turn_in_place(rng, fps, L, "spin", sign, 360 * turns, rng.uniform(4.0, 6.0))
    clip.slots.update(turns=turns, direction="left" if sign > 0 else "right")
    return clip


def gen_walk_turn(rng, fps, L):
    v = rng.uniform(0.9, 1.5)
    T = clip_frames(rng, fps, 4.0, 9.8, speed=v)
    sign = float(rng.choice([1.0, -1.0]))
    angle = np.deg2rad(float(rng.choice([90, 90, 180]))) * sign
    t_turn = rng.uniform(0.3, 0.6) * T / fps
    dur = abs(angle) / rng.uniform(1.0, 1.8)
    d0 = rng.uniform(-np.pi, np.pi)
    direction = keyed(T, fps, [(0, d0), (t_turn, d0), (t_turn + dur, d0 + angle), (T / fps, d0 + angle)])
    speed = speed_profile(T, fps, [(0, v), (t_turn, v), (t_turn + dur / 2, 0.6 * v), (t_turn + dur, v), (T / fps, v)])
    root = integrate_path(speed, direction, fps)
    J = locomote(L, fps, root, direction, Gait(cycle_hz=_cycle_hz(v), **WALK), rng, _overlay(rng, 0.15))
    slots = dict(direction="left" if sign > 0 else "right", angle=int(round(np.rad2deg(abs(angle)))))
    return Clip("walk_turn", J, slots, locomotion=True)


def gen_circle(rng, fps, L):
    v, radius = rng.uniform(0.8, 1.4), rng.uniform(0.8, 2.2)
    lap = 2 * np.pi * radius / v
    T = int(round(min(lap * rng.uniform(0.9, 1.05), 9.8) * fps)) + 1
    T = max(T, int(3.0 * fps) + 1)
    sign = float(rng.choice([1.0, -1.0]))
    speed = speed_profile(T, fps, [(0, v), (T / fps, v)])
    direction = rng.uniform(-np.pi, np.pi) + sign * np.cumsum(speed) / fps / radius
    root = integrate_path(speed, direction, fps)
    J = locomote(L, fps, root, direction, Gait(cycle_hz=_cycle_hz(v), **WALK), rng, _overlay(rng, 0.2))
    slots = dict(direction="left" if sign > 0 else "right", radius=radius, speed=_speed_word(v, 0.95, 1.25),
                 full=bool(lap <= 9.8))
    return Clip("circle", J, slots, locomotion=True)


def gen_zigzag(rng, fps, L):
    v = rng.uniform(0.9, 1.6)
    T = clip_frames(rng, fps, 4.0, 9.8, speed=v)
    seg = rng.uniform(0.9, 1.5)
    amp = np.deg2rad(rng.uniform(30, 50))
    d0 = rng.uniform(-np.pi, np.pi)
    n = int(np.ceil(T / fps / seg)) + 1
    keys = [(k * seg, d0 + amp * (1 if k % 2 else -1)) for k in range(n)]
    direction = keyed(T, fps, keys)
    root = integrate_path(speed_profile(T, fps, [(0, v), (T / fps, v)]), direction, fps)
    J = locomote(L, fps, root, direction, Gait(cycle_hz=_cycle_hz(v), **WALK), rng, _overlay(rng, 0.1))
    return Clip("zigzag", J, dict(count=max(2, int((T / fps) // seg))), locomotion=True)


def gen_stop_and_go(rng, fps, L):
    v = rng.uniform(0.9, 1.5)
    T = clip_frames(rng, fps, 5.0, 9.8, speed=v)
    stops = 1 if T / fps < 7.5 else int(rng.choice([1, 2]))
    dur = T / fps
    keys = [(0.0, v)]
    for k in range(stops):
        c = dur * (k + 1) / (stops + 1)
        pause = rng.uniform(0.6, 1.4)
        keys += [(c - pause / 2 - 0.7, v), (c - pause / 2, 0.0), (c + pause / 2, 0.0), (c + pause / 2 + 0.7, v)]
    keys.append((dur, v))
    speed = speed_profile(T, fps, keys, sigma_s=0.08)
    direction = np.full(T, rng.uniform(-np.pi, np.pi))
    root = integrate_path(speed, direction, fps)
    J = locomote(L, fps, root, direction, Gait(cycle_hz=_cycle_hz(v), **WALK), rng, _overlay(rng, 0.1))
    return Clip("stop_and_go", J, dict(count=stops), locomotion=True)


def gen_walk_stop(rng, fps, L):
    v = rng.uniform(0.9, 1.6)
    T = clip_frames(rng, fps, 3.5, 9.8, speed=v)
    t_stop = T / fps - rng.uniform(1.0, 1.8)
    speed = speed_profile(T, fps, [(0, v), (t_stop - 0.8, v), (t_stop, 0.0), (T / fps, 0.0)], sigma_s=0.08)
    direction = np.full(T, rng.uniform(-np.pi, np.pi))
    root = integrate_path(speed, direction, fps)
    J = locomote(L, fps, root, direction, Gait(cycle_hz=_cycle_hz(v), **WALK), rng, _overlay(rng, 0.15))
    return Clip("walk_stop", J, dict(distance=float(np.linalg.norm(root[-1] - root[0]))), locomotion=True)


def gen_forward_back(rng, fps, L):
    T = clip_frames(rng, fps, 4.0, 9.8)
    dur = T / fps
    v = rng.uniform(0.7, 1.2)
    half = dur / 2
    keys = [(0, 0.0), (0.6, v), (half - 0.9, v), (half - 0.3, 0.0), (half + 0.3, 0.0), (half + 0.9, -0.7 * v),
            (dur - 0.7, -0.7 * v), (dur, 0.0)]
    t = np.arange(T) / fps
    signed = np.interp(t, [k[0] for k in keys], [k[1] for k in keys])
    h = rng.uniform(-np.pi, np.pi)
    root = integrate_path(signed, np.full(T, h), fps)  # negative speed walks backwards, still facing h
    J = locomote(L, fps, root, np.full(T, h), Gait(cycle_hz=0.9, **WALK), rng)
    return Clip("forward_back", J, dict(distance=float(np.abs(signed).sum() / fps / 2)), locomotion=True)


def _in_place(rng, fps, L, family, gait_kw, hz):
    T = clip_frames(rng, fps, 2.5, 8.0)
    root = np.zeros((T, 2))
    J = locomote(L, fps, root, np.full(T, rng.uniform(-np.pi, np.pi)), Gait(cycle_hz=hz, always_step=True, **gait_kw),
                 rng, _overlay(rng, 0.2))
    return Clip(family, J, dict(), locomotion=True)


def gen_march_in_place(rng, fps, L):
    return _in_place(rng, fps, L, "march_in_place", dict(swing=0.40, lift=rng.uniform(0.18, 0.28), heel_raise=0.3),
                     rng.uniform(0.8, 1.0))


def gen_jog_in_place(rng, fps, L):
    return _in_place(rng, fps, L, "jog_in_place", dict(swing=0.58, lift=rng.uniform(0.12, 0.18), heel_raise=0.4),
                     rng.uniform(1.2, 1.45))


LOCOMOTION_FAMILIES = {
    name[len("gen_"):]: fn for name, fn in sorted(globals().items()) if name.startswith("gen_") and callable(fn)
}
