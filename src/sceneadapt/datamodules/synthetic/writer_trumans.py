"""Write the procedural scene-motion corpus in the TRUMANS release layout (docs/facts.md §4.1):

    trumans/human_joints.npy  (N, 22, 3) float32, 30 fps, world frame of each frame's scene
    trumans/seg_name.npy      (N,) unicode, one name per sequence (``<room>_seq<k>``)
    trumans/frame_id.npy      (N,) int64, frame number inside its sequence
    trumans/scene_list.npy    (S,) unicode room names; trumans/scene_flag.npy (N,) int64 index into it
    trumans/bad_frames.npy    (N,) bool, True = bad. About a third of the sequences carry one short
                              run (6-12 frames) of simulated tracking glitch: the whole body lifted
                              0.25 m. Loaders must skip clips touching them.
    trumans/Scene/<room>.npy  bool (300, 100, 400) occupancy at 2 cm (sceneadapt.scene.voxelize)
    trumans/Scene_mesh/<room>.obj  walls + furniture (no floor)
    trumans/room_layout.json  the rooms' interiors and furniture (:mod:`.layout`; not a release file)
    trumans/actions.json      per sequence, the walks and in-place actions placed in it, in frames
                              (:data:`ACTIONS_FILE`; not a release file): what the triplet captions of
                              :mod:`sceneadapt.datamodules.triplets` are written from

Each sequence chains walks between goals planned around the furniture (:mod:`.paths`), with
turns in place towards the next goal and pauses. Goals are drawn so that most walks' straight
start->goal line is blocked by furniture (``DETOUR_PROB``: the path must detour, which is what a
scene-conditional model can learn from the room), and many end at a table, desk, shelf or cabinet,
turning to face it (``FACE_KINDS``); the motion slows and stops before obstacles. At a goal the person does an in-place
action ``ACTION_PROB`` of the time (:data:`SCENE_ACTIONS`: waves, stretches, bows, kicks, jumps in
place...; :func:`splice_action`), as TRUMANS's captures walk to an object and act there: a corpus of
walks alone teaches a scene-conditional model that a scene means walking, which scene guidance then
amplifies into travel for texts that should stay in place (benchmarks/RESULTS.md,
"Embedded world: rooms, detours, collisions and local grid coverage"). Every sequence is checked against
its room's clearance map (all 22 joints, every frame: >= 4 cm from any occupied column, over all
heights), so CFR is 0 by construction; the tests confirm it with ``SDFGrid``.
"""

from __future__ import annotations

import json
from concurrent.futures import Executor
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from sceneadapt.datamodules.synthetic.actions import BODY_FAMILIES
from sceneadapt.datamodules.synthetic.kit import locomote, smooth01
from sceneadapt.datamodules.synthetic.layout import BODY_RADIUS, FurniturePiece, line_blocked, write_room_layout
from sceneadapt.datamodules.synthetic.locomotion import _cycle_hz
from sceneadapt.datamodules.synthetic.paths import ClearanceMap, free_points, plan_path, time_path
from sceneadapt.datamodules.synthetic.rooms import MIN_OPEN_M2, OPEN_CLEARANCE, PLAN_RADIUS, make_room
from sceneadapt.datamodules.synthetic.skeleton_motion import Gait, target_bone_lengths
from sceneadapt.datamodules.synthetic.writer_hml import remove_stale
from sceneadapt.datamodules.triplets import ACTIONS_FILE
from sceneadapt.io import atomic_path, atomic_write, save_npy
from sceneadapt.motion import T2M_SKELETON
from sceneadapt.motion.kinematics import facing_direction

FPS = 30
MIN_CLEARANCE = 0.04  # m: every joint keeps this floor-plan distance to any occupied column, so its
                      # 3-D signed distance is >= 0.04 - one voxel > -0.02 (the CFR tolerance)
GLITCH_LIFT = 0.25
FACE_KINDS = ("table", "desk", "shelf", "cabinet", "island")  # walks end at these, facing them
AT_PIECE = (0.6, 0.9)  # m: a goal at a piece stands this far from its footprint (arm's length: room to act)
DETOUR_PROB = 0.7  # of the walks, this share asks for a goal whose straight line is blocked (if one is drawn)
GOAL_CANDIDATES = 12
# In-place families a goal's pause can hold: feet planted at the locomotion stance's 10 cm half width
# (squat's wider stance would slide the feet in the blend) and the heading kept (no turns or spins).
SCENE_ACTIONS = ("wave", "clap", "raise_arms", "stretch", "bow", "look_around", "punch", "stand", "kick",
                 "jump_in_place", "jumping_jacks")
ACTION_PROB = 0.5
# facing a piece at arm's length, actions that reach forward (punch, kick, bow) would be dropped by the
# clearance check (splice_action) nearly always; these keep the hands up, at the sides or close in
FACING_ACTIONS = ("wave", "clap", "raise_arms", "stretch", "jump_in_place", "jumping_jacks")
ACTION_LEAD_S, ACTION_TAIL_S = 0.3, 0.4  # standing around an action: the steps of the walk before it
                                         # settle, and the next walk's feet start 0.25 s early (gait_feet)
BLEND_S = 0.4  # s: the action's first/last pose eased into the standing pose of the pause


def _wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _box_point(xz: np.ndarray, box) -> np.ndarray:
    """The nearest point (..., 2) of a footprint box (x0, z0, x1, z1) to points (..., 2)."""
    return np.stack([np.clip(xz[..., 0], box[0], box[2]), np.clip(xz[..., 1], box[1], box[3])], -1)


def _turn(heading: float, target: float) -> tuple[np.ndarray, float]:
    """Headings (n,) of an eased turn in place from ``heading`` to ``target`` (wrapped), and the end."""
    turn = _wrap(target - heading)
    n = int((abs(turn) / 1.8 + 0.2) * FPS)
    w = np.clip(np.arange(1, n + 1) / n, 0, 1)
    return heading + turn * w * w * (3 - 2 * w), heading + turn


def make_sequence(rng: np.random.Generator, cmap: ClearanceMap, lengths: np.ndarray,
                  duration: tuple[float, float] = (14.0, 40.0),
                  pieces: tuple[FurniturePiece, ...] = ()) -> tuple[np.ndarray, list[list]] | None:
    """Joints (T, 22, 3) at 30 fps of one sequence of walks, turns and stops, and the events placed in it
    (``[kind, first frame, end frame, what]``: ``["walk", a, b, piece kind or ""]``, ``["action", a, b,
    family]``), or None if planning failed. ``pieces``: the room's furniture; walks end in front of those of
    ``FACE_KINDS``, facing them."""
    open_pts = free_points(cmap, OPEN_CLEARANCE)
    near_pts = free_points(cmap, PLAN_RADIUS + 0.02)
    near_pts = near_pts[cmap.at(near_pts) < 0.65]
    if len(open_pts) == 0:
        return None
    faced = [f for f in pieces if f.kind in FACE_KINDS]
    arm = free_points(cmap, AT_PIECE[0])
    dist = [np.linalg.norm(arm - _box_point(arm, f.box), axis=-1) for f in faced]
    at = [(d < AT_PIECE[1]) & (cmap.at(arm) < d + 0.05) for d in dist]  # this piece is the nearest geometry
    spots = np.concatenate([arm[m] for m in at]) if faced else np.zeros((0, 2))
    spot_box = [f.box for f, m in zip(faced, at) for _ in range(int(m.sum()))]
    spot_kind = [f.kind for f, m in zip(faced, at) for _ in range(int(m.sum()))]

    def draw_goal():  # (x/z, the box to face or None, its piece's kind or "")
        u = rng.random()
        if len(spots) and u < 0.5:
            k = int(rng.integers(len(spots)))
            return spots[k], spot_box[k], spot_kind[k]
        pool = near_pts if (len(near_pts) and u < 0.75) else open_pts
        return pool[int(rng.integers(len(pool)))], None, ""

    target = rng.uniform(*duration)
    pos = open_pts[int(rng.integers(len(open_pts)))]
    heading = float(rng.uniform(-np.pi, np.pi))
    stand = int(rng.uniform(0.5, 1.2) * FPS)
    roots, heads = [np.repeat(pos[None], stand, 0)], [np.full(stand, heading)]
    actions: list[tuple[int, np.ndarray, str]] = []  # (first frame, joints, family) of the in-place actions
    events: list[list] = []
    total, v_max, tries = stand / FPS, rng.uniform(0.9, 1.4), 0
    while total < target and tries < 30:
        tries += 1
        # a goal a metre away at least (small rooms: still a walk); blocked straight lines preferred
        cands = [c for c in (draw_goal() for _ in range(GOAL_CANDIDATES)) if np.linalg.norm(c[0] - pos) >= 1.0]
        if not cands:
            continue
        if rng.random() < DETOUR_PROB:
            cands = [c for c in cands if line_blocked(cmap, pos, c[0], BODY_RADIUS)] or cands
        goal, box, kind = cands[0]
        path = plan_path(cmap, pos, goal, PLAN_RADIUS)
        if path is None:
            continue
        walk, direction = time_path(path, FPS, v_max)
        # turn in place towards the walk's first direction, then walk, then pause
        turned, heading = _turn(heading, float(direction[min(5, len(direction) - 1)]))
        roots.append(np.repeat(pos[None], len(turned), 0))
        heads.append(turned)
        direction = heading + np.array([_wrap(d - heading) for d in direction])
        direction = heading + np.unwrap(direction - heading)
        events.append(["walk", sum(len(r) for r in roots), sum(len(r) for r in roots) + len(walk), kind])
        roots.append(walk)
        heads.append(direction)
        pos, heading = walk[-1], float(direction[-1])
        n = len(turned) + len(walk)
        if box is not None:  # at a piece: turn to face its nearest point
            aim = _box_point(pos, box) - pos
            turned, heading = _turn(heading, float(np.arctan2(aim[0], aim[1])))
            roots.append(np.repeat(pos[None], len(turned), 0))
            heads.append(turned)
            n += len(turned)
        pause = int(rng.uniform(0.5, 1.5) * FPS)
        if rng.random() < ACTION_PROB:
            families = SCENE_ACTIONS if box is None else FACING_ACTIONS
            family = families[int(rng.integers(len(families)))]
            action = BODY_FAMILIES[family](rng, FPS, lengths).joints
            lead, tail = int(ACTION_LEAD_S * FPS), int(ACTION_TAIL_S * FPS)
            actions.append((sum(len(r) for r in roots) + lead, action, family))  # walk included
            pause = lead + len(action) + tail
        roots.append(np.repeat(pos[None], pause, 0))
        heads.append(np.full(pause, heading))
        total += (n + pause) / FPS
    if total < duration[0]:
        return None
    root, head = np.concatenate(roots), np.unwrap(np.concatenate(heads))
    gait = Gait(cycle_hz=_cycle_hz(v_max), swing=0.40, lift=0.10)
    J = locomote(lengths, FPS, root, head, gait, rng, pad_s=0.5)
    for start, action, family in actions:
        placed = splice_action(J, start, action, cmap)
        if placed is not J:  # left out when it would touch the furniture: then no event
            events.append(["action", start, start + len(action), family])
        J = placed
    return J, sorted(events, key=lambda e: e[1])


def body_yaw(pose: np.ndarray) -> float:
    """Yaw (the convention of ``facing``) of one pose (22, 3), from its hips and shoulders."""
    fwd = facing_direction(pose[None], T2M_SKELETON.face_joints, reference_hip_order=False)[0]
    return float(np.arctan2(fwd[0], fwd[2]))


def splice_action(J: np.ndarray, start: int, action: np.ndarray, cmap: ClearanceMap) -> np.ndarray:
    """``J`` (T, 22, 3) with frames ``[start, start + n)`` of a standing pause replaced by the in-place
    ``action`` (n, 22, 3, any placement), turned and moved onto the pause's pose; its first and last
    ``BLEND_S`` are eased from and back to that pose so the sequence stays continuous. An action that
    would come closer than ``MIN_CLEARANCE`` to the furniture is left out (the pause stays a pause)."""
    n = len(action)
    rest, back = J[start], J[start + n - 1]
    d = body_yaw(rest) - body_yaw(action[0])
    c, s = np.cos(d), np.sin(d)
    dx, dz = action[..., 0] - action[0, 0, 0], action[..., 2] - action[0, 0, 2]
    placed = action.astype(np.float64).copy()
    placed[..., 0] = dx * c + dz * s + rest[0, 0]  # the rotation about Y taking facing(a) to facing(a + d)
    placed[..., 2] = -dx * s + dz * c + rest[0, 2]
    k = np.arange(n) / FPS
    w_in = 1.0 - smooth01(k / BLEND_S)
    w_out = smooth01((k - (n - 1) / FPS + BLEND_S) / BLEND_S)
    placed += w_in[:, None, None] * (rest - placed[0]) + w_out[:, None, None] * (back - placed[-1])
    if float(cmap.at(placed[..., [0, 2]]).min()) < MIN_CLEARANCE:
        return J
    out = J.copy()
    out[start:start + n] = placed
    return out


def draw_room(seed: int, r: int):
    """Room ``r`` of the world with ``seed`` (:func:`~.rooms.make_room` on its own stream), its occupancy
    grid and clearance map. A room too crowded to walk in is drawn again (same stream: still seeded)."""
    from sceneadapt.scene import TRUMANS_LAYOUT, voxelize

    room_rng = np.random.default_rng([seed, 2, r])
    for _ in range(20):
        room = make_room(room_rng, f"room_{r:03d}")
        grid = voxelize(room.parts, layout=TRUMANS_LAYOUT)
        cmap = ClearanceMap.from_occupancy(grid.occupancy, (grid.origin[0], grid.origin[2]), float(grid.spacing[0]))
        if len(free_points(cmap, OPEN_CLEARANCE)) * 0.01 >= MIN_OPEN_M2:
            break
    return room, grid, cmap


def write_room(root: Path, r: int, seqs_per_room: int, seed: int) -> dict:
    """Write room ``r``'s ``Scene/`` and ``Scene_mesh/`` files; return its layout and sequences."""
    room, grid, cmap = draw_room(seed, r)
    lengths = target_bone_lengths()
    grid.save(root / "Scene" / f"{room.name}.npy")
    with atomic_path(root / "Scene_mesh" / f"{room.name}.obj") as tmp:
        room.mesh().export(tmp, file_type="obj", include_normals=False, include_texture=False)
    out = {"name": room.name, "layout": room.layout(), "seqs": [], "skipped": 0, "min_clear": np.inf}
    for q in range(seqs_per_room):
        rng = np.random.default_rng([seed, 2, r, q])
        for _ in range(6):
            made = make_sequence(rng, cmap, lengths, pieces=tuple(room.pieces))
            if made is None:
                J = None
                continue
            J, events = made
            d = float(cmap.at(J[..., [0, 2]]).min())
            if d >= MIN_CLEARANCE:
                break
            J = None
        if J is None:
            out["skipped"] += 1
            continue
        out["min_clear"] = min(out["min_clear"], d)
        b = np.zeros(len(J), dtype=bool)
        if rng.random() < 0.35:
            a = int(rng.integers(FPS, len(J) - 2 * FPS))
            b[a:a + int(rng.integers(6, 13))] = True
            J = J.copy()
            J[b, :, 1] += GLITCH_LIFT
        out["seqs"].append((q, J.astype(np.float32), b, events))
    return out


def write_trumans(root: str | Path, n_rooms: int, seqs_per_room: int, seed: int, progress: bool = True,
                  pool: Executor | None = None) -> dict:
    """Write ``n_rooms`` rooms with ``seqs_per_room`` sequences each under ``root`` (``trumans/``), one
    room per task of ``pool`` when given (the same bytes either way)."""
    root = Path(root)
    bar = tqdm(total=n_rooms, desc="scene-motion rooms", unit="room", disable=not progress)
    if pool is None:
        rooms = []
        for r in range(n_rooms):
            rooms.append(write_room(root, r, seqs_per_room, seed))
            bar.update(1)
    else:
        jobs = [pool.submit(write_room, root, r, seqs_per_room, seed) for r in range(n_rooms)]
        rooms = []
        for job in jobs:  # in room order
            rooms.append(job.result())
            bar.update(1)
    bar.close()
    joints, seg, fid, flag, bad, placed = [], [], [], [], [], {}
    for r, room in enumerate(rooms):
        for q, J, b, events in room["seqs"]:
            joints.append(J)
            placed[f"{room['name']}_seq{q:03d}"] = events
            seg += [f"{room['name']}_seq{q:03d}"] * len(J)
            fid.append(np.arange(len(J)))
            flag.append(np.full(len(J), r))
            bad.append(b)
    if not joints:
        raise RuntimeError("no scene-motion sequence could be planned")
    names = [room["name"] for room in rooms]
    save_npy(root / "human_joints.npy", np.concatenate(joints))
    save_npy(root / "seg_name.npy", np.array(seg))
    save_npy(root / "frame_id.npy", np.concatenate(fid).astype(np.int64))
    save_npy(root / "scene_list.npy", np.array(names))
    save_npy(root / "scene_flag.npy", np.concatenate(flag).astype(np.int64))
    save_npy(root / "bad_frames.npy", np.concatenate(bad))
    write_room_layout(root, [room["layout"] for room in rooms])
    with atomic_write(root / ACTIONS_FILE, "w") as f:
        json.dump({"fps": FPS, "sequences": placed}, f, indent=1, sort_keys=True)
    remove_stale(root, {"Scene": ".npy", "Scene_mesh": ".obj"}, set(names), r"room_\d{3}")
    pieces = [f for room in rooms for f in room["layout"].furniture]
    return {"dir": str(root), "rooms": n_rooms, "sequences": len(joints),
            "skipped_sequences": sum(room["skipped"] for room in rooms),
            "frames": int(sum(len(j) for j in joints)), "bad_frames": int(np.concatenate(bad).sum()),
            "furniture": len(pieces), "free_standing": sum(f.free_standing for f in pieces),
            "min_clearance": min(room["min_clear"] for room in rooms)}
