"""Would an observer call a generated motion right? Kinematic checks per action family.

Each check reads the joints ``(T, 22, 3)`` (Y-up, metres, the clip's canonical frame: frame-0 pelvis at
the origin facing +Z) and says whether the motion shows the family's signature:

- ``walk``: the pelvis travels forward (along the initial facing) by more than ``min_travel`` metres;
- ``turn``: the body's facing turns by more than 45°;
- ``jump``: the pelvis rises well above its standing height (vertical excursion > 10 cm) and both
  feet leave the floor at once;
- ``wave``: a wrist rises above the head's height minus 10 cm and moves from side to side;
- ``circle``: the pelvis path keeps turning one way through more than 180° while travelling more than
  1.5 m (a 6-second window holds about half to one full circle of the world's circles).

These are deliberately coarse (a signal an animator would see at a glance), used by the Stage 0
quality test and benchmark, not as a metric in the paper's tables.
"""

from __future__ import annotations

import numpy as np

PELVIS, L_HIP, R_HIP, L_FOOT, R_FOOT, HEAD, L_WRIST, R_WRIST = 0, 1, 2, 10, 11, 15, 20, 21


def facing_angles(joints: np.ndarray) -> np.ndarray:
    """(T,) unwrapped facing angle about +Y from the hips' across vector (0 = +Z)."""
    across = joints[:, R_HIP] - joints[:, L_HIP]
    fwd = np.stack([across[:, 2], -across[:, 0]], -1)  # cross(+Y, across) -> (x, z), as process_file
    ang = np.arctan2(fwd[:, 0], fwd[:, 1])
    return np.unwrap(ang)


def forward_travel(joints: np.ndarray) -> float:
    """Pelvis displacement along the frame-0 facing direction, metres."""
    a0 = facing_angles(joints[:1])[0]
    d = joints[-1, PELVIS, [0, 2]] - joints[0, PELVIS, [0, 2]]
    return float(d[0] * np.sin(a0) + d[1] * np.cos(a0))


def check_walk(joints: np.ndarray, min_travel: float = 1.0) -> bool:
    return forward_travel(joints) > min_travel


def check_turn(joints: np.ndarray, min_degrees: float = 45.0) -> bool:
    a = facing_angles(joints)
    return bool(np.degrees(np.abs(a[-5:].mean() - a[:5].mean())) > min_degrees)


def check_jump(joints: np.ndarray, fps: float = 20.0) -> bool:
    y = joints[:, PELVIS, 1]
    feet = joints[:, [L_FOOT, R_FOOT], 1].min(axis=1)
    airborne = feet > 0.08
    return bool(y.max() - np.median(y) > 0.10 and airborne.any())


def check_wave(joints: np.ndarray, fps: float = 20.0) -> bool:
    head = joints[:, HEAD, 1]
    best = False
    for w in (L_WRIST, R_WRIST):
        up = joints[:, w, 1] > head - 0.10
        if up.sum() < 0.5 * fps:
            continue
        x = joints[up, w, 0] - joints[up, PELVIS, 0]
        best |= bool(x.max() - x.min() > 0.15)
    return best


def check_circle(joints: np.ndarray, min_degrees: float = 180.0, min_path: float = 1.5) -> bool:
    p = joints[:, PELVIS, :][:, [0, 2]]
    v = np.diff(p, axis=0)
    speed = np.linalg.norm(v, axis=1)
    moving = speed > 1e-3
    if moving.sum() < 4:
        return False
    ang = np.unwrap(np.arctan2(v[moving, 0], v[moving, 1]))
    return bool(np.degrees(abs(ang[-1] - ang[0])) > min_degrees and speed.sum() > min_path)


CHECKS = {"walk": check_walk, "turn": check_turn, "jump": check_jump, "wave": check_wave, "circle": check_circle}

# Held-out style captions per family (phrasings an observer would use).
PROMPTS = {
    "walk": "a person walks forward",
    "turn": "a person turns around to the left",
    "jump": "a person jumps up and down in place",
    "wave": "a person waves with the right hand",
    "circle": "a person walks in a circle",
}


def judge(family: str, joints: np.ndarray, fps: float = 20.0) -> bool:
    """Does ``joints`` (T, 22, 3) show ``family``'s signature? (module docstring)."""
    fn = CHECKS[family]
    return bool(fn(joints, fps) if family in ("jump", "wave") else fn(joints))


def judge_model(model, n: int = 4, seconds: float = 6.0, guidance: float | None = None, steps: int = 25, seed: int = 1,
                guidance_interval: tuple[float, float] | None | str = "model") -> dict[str, float]:
    """Sample ``n`` clips per family prompt from a text-to-motion stage module and return the
    fraction judged right per family (``model`` has ``sample(conditions, lengths, sampling)``, ``to_joints``).

    The clips are sampled as the model's recipe samples: text guidance ``guidance`` (None: the model's
    ``sampling.w_t``) on its ``sampling.guidance_interval`` (``"model"``; None: guidance at every step),
    with ``steps`` DDIM steps."""
    from sceneadapt.diffusion.samplers import SamplingOptions
    from sceneadapt.stages.common import Conditions

    frames = min(int(round(seconds * model.fps)), model.max_frames)
    w = model.guidance if guidance is None else guidance
    interval = model.guidance_interval if guidance_interval == "model" else guidance_interval
    rates = {}
    for family, prompt in PROMPTS.items():
        x = model.sample(Conditions(text_emb=model.encode_text([prompt] * n)), [frames] * n,
                         SamplingOptions(w_t=w, steps=steps, sampler="ddim", spacing="uniform", seed=seed, progress=False,
                                         guidance_interval=interval))
        joints = model.to_joints(x).detach().cpu().numpy()
        rates[family] = sum(judge(family, j, model.fps) for j in joints) / n
    return rates
