"""Probes of whether a scene model reads the room it is given, not only what every room's grid says.

Each probe changes one thing of the grid a SceneAdapt model samples with, keeps the seeds, and measures
what the motion does (all in the clip's canonical frame: frame 0 at the origin facing +Z):

- **Obstacle on the path** (:func:`obstacle_probe`): start poses with a free corridor ahead, a goal pose
  ``goal_distance`` ahead (one late keyframe), the same grid with and without a box on the straight
  line ``box_distance`` ahead. It reports the share of samples whose pelvis leaves the line by more than
  ``detour_m``, their frames colliding with the box (against the same sampling at w_s = 0, which sees no
  scene), and, with the box shifted ``box_shift`` to either side, whether the detour passes on the open
  side in both.
- **Turned room** (:func:`turned_room_probe`): the grid of each start turned 180° about it, same seeds;
  the share of pairs whose direction of travel turns by more than 90°.
- **Furniture only** (:func:`furniture_only_probe`): each start's grid against a walls-only grid of the same
  room (the embedded world's layout, furniture removed), same seeds, scored on the frames colliding with
  furniture in the real room.
- **This room vs another** (:func:`paired_difference`): D(∅,S) against D(∅,S′) (the evaluation's no-text
  rows) as a paired difference of per-clip CFR over the same entries and seeds.

The boxes are added analytically: to the local grid by the grid's own occupancy rule (a cell is
occupied where some of its sample points lie deeper than δ inside), and to the collision count as the
box's own signed distance, so no room file changes. Shares carry the normal 95% interval
``1.96 √(p (1 − p) / n)``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
import torch

from sceneadapt.errors import InputError
from sceneadapt.scene.local import LocalGridSpec, local_cell_centres
from sceneadapt.scene.sdf import COLLISION_DELTA
from sceneadapt.stages.common import Conditions
from sceneadapt.diffusion.samplers import SamplingOptions


@dataclass(frozen=True)
class ProbeConfig:
    """The probes' scene edits and sampling (recipe section ``probes:``; metres, seconds).

    ``box_size`` is (lateral x, height y, depth z); ``box_shift`` the lateral offset of the side test;
    ``corridor`` the half width that must be free of geometry along the line (pelvis to goal);
    ``caption`` the text every probe samples with (``""``: no text), ``w_s`` the scene guidance the
    probed rows use."""

    enabled: bool = False
    num: int = 32
    seconds: float = 4.0
    caption: str = "a person walks forward."
    w_s: float = 1.0
    goal_distance: float = 3.0
    box_distance: float = 1.5
    box_size: tuple[float, float, float] = (0.6, 1.0, 0.6)
    box_shift: float = 0.25
    detour_m: float = 0.35
    corridor: float = 0.45

    def __post_init__(self) -> None:
        if self.num < 1 or self.seconds <= 0 or self.w_s < 0:
            raise ValueError("probes: num must be >= 1, seconds > 0 and w_s >= 0")
        if min(self.box_size) <= 0 or self.detour_m <= 0 or self.corridor <= 0:
            raise ValueError("probes: box_size, detour_m and corridor must be positive")
        if not 0 < self.box_distance < self.goal_distance:
            raise ValueError(f"probes.box_distance must lie between 0 and goal_distance ({self.goal_distance}), "
                             f"got {self.box_distance}")

    def check_inside(self, spec: LocalGridSpec) -> None:
        """Every box the probes place (shifted either way) and the goal must lie inside the model's grid."""
        (xlo, xhi), (ylo, yhi), (zlo, zhi) = spec.extent
        hx, hz = self.box_size[0] / 2 + abs(self.box_shift), self.box_size[2] / 2
        if not (xlo <= -hx and hx <= xhi and zlo <= self.box_distance - hz and self.box_distance + hz <= zhi
                and self.box_size[1] <= yhi - ylo and self.goal_distance <= zhi):
            raise InputError("probes", f"a box at {self.box_distance:g} m ahead (size {list(self.box_size)}, shifted "
                                       f"±{self.box_shift:g} m) or the goal at {self.goal_distance:g} m lies outside the "
                                       f"model's local grid {[list(e) for e in spec.extent]}")


def share(flags: np.ndarray) -> dict[str, float]:
    """``{"mean": p, "ci": 1.96 √(p(1−p)/n), "n": n}`` of a boolean array (NaN mean when empty)."""
    n = int(flags.size)
    p = float(flags.mean()) if n else float("nan")
    return {"mean": p, "ci": 1.96 * math.sqrt(p * (1 - p) / n) if n else float("nan"), "n": n}


def mean_ci(values: np.ndarray) -> dict[str, float]:
    """``{"mean", "ci": 1.96 · std / √n, "n"}`` of a sample of numbers (population std, as the report's cells)."""
    n = int(values.size)
    return {"mean": float(values.mean()) if n else float("nan"),
            "ci": 1.96 * float(values.std()) / math.sqrt(n) if n else float("nan"), "n": n}


# --------------------------------------------------------------------------- scene edits
def box_sdf(points: torch.Tensor, centre: Sequence[float], size: Sequence[float]) -> torch.Tensor:
    """Signed distance ``(...)`` of ``points (..., 3)`` to an axis-aligned box (negative inside)."""
    c = torch.as_tensor(centre, dtype=points.dtype, device=points.device)
    h = torch.as_tensor(size, dtype=points.dtype, device=points.device) / 2
    q = (points - c).abs() - h
    return q.clamp_min(0).norm(dim=-1) + q.amax(-1).clamp_max(0)


def box_cells(spec: LocalGridSpec, centre: Sequence[float], size: Sequence[float], samples: int = 3,
              delta: float = COLLISION_DELTA) -> torch.Tensor:
    """``spec.shape`` float32 0/1: the cells the box occupies by the grid's collision rule (some of the
    cell's ``samples³`` points deeper than ``delta`` inside), in the canonical frame."""
    cells = local_cell_centres(spec.shape, spec.extent)
    side = torch.tensor([(hi - lo) / n for n, (lo, hi) in zip(spec.shape, spec.extent)], dtype=torch.float64)
    u = (torch.arange(samples, dtype=torch.float64) + 0.5) / samples - 0.5
    offsets = torch.stack(torch.meshgrid(u, u, u, indexing="ij"), -1).reshape(-1, 3) * side
    d = box_sdf(cells[..., None, :] + offsets, centre, size)
    return (d.amin(-1) < -delta).to(torch.float32)


def free_corridor_heading(sdf, x: float, z: float, heading: float, length: float, half_width: float,
                          tries: int = 8) -> float | None:
    """The first of ``heading + k·2π/tries`` along which a corridor ``length`` long and ``half_width`` wide
    (floor to 1.6 m) is free of the room's geometry (SDF > 0 at every probed point), or None."""
    s = torch.linspace(0.0, length, max(2, int(length / 0.1)), dtype=torch.float64)
    lat = torch.tensor([-half_width, 0.0, half_width], dtype=torch.float64)
    ys = torch.tensor([0.1, 0.8, 1.6], dtype=torch.float64)
    S, L, Y = torch.meshgrid(s, lat, ys, indexing="ij")
    for k in range(tries):
        h = heading + 2 * math.pi * k / tries
        fx, fz = math.sin(h), math.cos(h)  # forward; lateral is (cos h, −sin h)
        pts = torch.stack([x + S * fx + L * math.cos(h), Y, z + S * fz - L * math.sin(h)], -1)
        if float(sdf.query(pts.reshape(-1, 3).float().to(sdf.device)).min()) > 0.0:
            return h
    return None


# --------------------------------------------------------------------------- motion measures
def pelvis_deviation(canon: torch.Tensor, lengths: torch.Tensor, goal_distance: float) -> np.ndarray:
    """``(B,)`` the largest lateral distance (m) of the pelvis from the straight start→goal line (the
    canonical +Z axis) over the valid frames whose z lies between the start and the goal."""
    p = canon[:, :, 0]
    valid = torch.arange(p.shape[1])[None] < lengths[:, None]
    on = valid & (p[..., 2] >= 0) & (p[..., 2] <= goal_distance)
    return torch.where(on, p[..., 0].abs(), torch.zeros_like(p[..., 0])).amax(1).numpy()


def box_collision_frames(canon: torch.Tensor, lengths: torch.Tensor, centre: Sequence[float], size: Sequence[float],
                         delta: float = COLLISION_DELTA) -> np.ndarray:
    """``(B,)`` valid frames with some joint deeper than ``delta`` inside the box (canonical joints ``(B, T, J, 3)``)."""
    inside = (box_sdf(canon.double(), centre, size) < -delta).any(-1)
    valid = torch.arange(canon.shape[1])[None] < lengths[:, None]
    return (inside & valid).sum(1).numpy()


def passing_side(canon: torch.Tensor, lengths: torch.Tensor, z: float, reach: float = 0.4) -> np.ndarray:
    """``(B,)`` the mean lateral x (m) of the pelvis over the valid frames within ``reach`` of depth ``z``
    (0 where none): its sign is the side the motion passes a box at ``z`` on."""
    p = canon[:, :, 0]
    valid = torch.arange(p.shape[1])[None] < lengths[:, None]
    near = valid & ((p[..., 2] - z).abs() <= reach)
    return (torch.where(near, p[..., 0], torch.zeros_like(p[..., 0])).sum(1) / near.sum(1).clamp_min(1)).numpy()


def travel_heading(canon: torch.Tensor, lengths: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """``(B,)`` direction (rad, 0 = +Z) and length (m) of the pelvis's displacement from frame 0 to its last frame."""
    last = canon[torch.arange(canon.shape[0]), (lengths - 1).clamp_min(0), 0]
    d = last - canon[:, 0, 0]
    return torch.atan2(d[:, 0], d[:, 2]).numpy(), d[:, [0, 2]].norm(dim=-1).numpy()


def paired_difference(a: Sequence[dict[str, np.ndarray]], b: Sequence[dict[str, np.ndarray]]) -> dict[str, float]:
    """Per-clip CFR of the records ``a`` minus those of ``b``, replication by replication (``a[r]`` and
    ``b[r]`` matched by ``entry``): ``{"mean", "ci", "n"}`` over every matched (replication, entry). The
    evaluation's rows share entries and seeds, so the difference removes what the two have in common."""
    def per_entry(rec):
        return {int(e): c / v for e, c, v in zip(rec["entry"], rec["colliding_frames"], rec["valid_frames"]) if v > 0}

    diffs = []
    for ra, rb in zip(a, b):
        pa, pb = per_entry(ra), per_entry(rb)
        diffs += [pa[k] - pb[k] for k in sorted(set(pa) & set(pb))]
    return mean_ci(np.array(diffs, dtype=np.float64))


# --------------------------------------------------------------------------- the sampled probes
Sampler = Callable[[torch.Tensor, float, int, dict], torch.Tensor]
"""``(grids (B, 1, X, Y, Z), w_s, seed, extra sampling keywords) -> canonical joints (B, T, 22, 3)``."""


def goal_keyframes(model, B: int, T: int, distance: float) -> dict[str, torch.Tensor]:
    """A goal pose ``distance`` ahead at the last frame: the model's mean pose (normalised zeros) with its
    root at (0, distance), heading 0; ``{"keyframes" (B, T, 263), "key_mask" (B, T)}``."""
    keys = torch.zeros(B, T, 263, device=model.device)
    raw = torch.tensor([0.0, 0.0, distance], device=model.device)
    keys[:, -1, :3] = (raw - model.mean[:3]) / model.std[:3]
    mask = torch.zeros(B, T, dtype=torch.bool, device=model.device)
    mask[:, -1] = True
    return {"keyframes": keys, "key_mask": mask}


def obstacle_probe(sample: Sampler, base_grids: torch.Tensor, spec: LocalGridSpec, cfg: ProbeConfig, T: int,
                   goal: dict[str, torch.Tensor], seed: int) -> dict[str, Any]:
    """The obstacle probe on ``base_grids`` (B, 1, X, Y, Z): the starts' own local grids (free corridor ahead)."""
    cfg.check_inside(spec)
    B = base_grids.shape[0]
    lengths = torch.full((B,), T)
    centre = lambda dx: (dx, cfg.box_size[1] / 2, cfg.box_distance)  # noqa: E731
    boxed = lambda dx: torch.maximum(base_grids, box_cells(spec, centre(dx), cfg.box_size)[None, None])  # noqa: E731
    run = lambda grids, w: sample(grids, w, seed, goal)  # noqa: E731
    free, box, blind = run(base_grids, cfg.w_s), run(boxed(0.0), cfg.w_s), run(boxed(0.0), 0.0)
    left, right = run(boxed(-cfg.box_shift), cfg.w_s), run(boxed(cfg.box_shift), cfg.w_s)
    hits = box_collision_frames(box, lengths, centre(0.0), cfg.box_size)
    hits_blind = box_collision_frames(blind, lengths, centre(0.0), cfg.box_size)
    side_l = passing_side(left, lengths, cfg.box_distance)
    side_r = passing_side(right, lengths, cfg.box_distance)
    return {
        "detour_with_box": share(pelvis_deviation(box, lengths, cfg.goal_distance) > cfg.detour_m),
        "detour_without_box": share(pelvis_deviation(free, lengths, cfg.goal_distance) > cfg.detour_m),
        "box_frames": mean_ci(hits.astype(np.float64)),
        "box_frames_ws0": mean_ci(hits_blind.astype(np.float64)),
        "box_frames_ratio": {"mean": float(hits.sum() / hits_blind.sum()) if hits_blind.sum() else float("nan"),
                             "ci": 0.0, "n": B},
        "open_side": share((side_l > 0) & (side_r < 0)),  # box at −x: pass at +x; box at +x: pass at −x
    }


def turned_room_probe(sample: Sampler, grids: torch.Tensor, turned: torch.Tensor, T: int, w_s: float, seed: int,
                      min_travel: float = 0.3) -> dict[str, Any]:
    """Same seeds with each start's own grid and the grid turned 180° about the start; pairs where both
    travel at least ``min_travel`` m count."""
    lengths = torch.full((grids.shape[0],), T)
    a, b = sample(grids, w_s, seed, {}), sample(turned, w_s, seed, {})
    (ha, la), (hb, lb) = travel_heading(a, lengths), travel_heading(b, lengths)
    moving = (la >= min_travel) & (lb >= min_travel)
    turn = np.abs((hb - ha + np.pi) % (2 * np.pi) - np.pi)
    return {"turned_over_90": share(turn[moving] > np.pi / 2), "turn_deg": mean_ci(np.degrees(turn[moving])),
            "moving_pairs": {"mean": float(moving.sum()), "ci": 0.0, "n": int(moving.size)}}


def furniture_only_probe(sample: Sampler, grids: torch.Tensor, walls_only: torch.Tensor, entries: Sequence[Any], scenes,
                         T: int, w_s: float, seed: int) -> dict[str, Any]:
    """Same seeds with each start's grid and its walls-only grid (furniture removed); both scored in the real
    room on the frames colliding with furniture (``scenes.furniture_scores``), per clip as a share of frames."""
    from sceneadapt.eval.scenes import place_in_scene

    lengths = torch.full((grids.shape[0],), T)
    names = [e.scene for e in entries]
    share_of = lambda canon: scenes.furniture_scores(place_in_scene(canon, entries), lengths, names)["furniture_frames"] / T  # noqa: E731
    full, bare = share_of(sample(grids, w_s, seed, {})), share_of(sample(walls_only, w_s, seed, {}))
    diff = mean_ci(full - bare)
    return {"furniture_frames_full": mean_ci(full), "furniture_frames_walls_only": mean_ci(bare), "furniture_diff": diff,
            "furniture_diff_upper": {**diff, "mean": diff["mean"] + diff["ci"]}}


def probe_starts(entries: Sequence[Any], scenes, cfg: ProbeConfig) -> list[Any]:
    """Up to ``cfg.num`` of ``entries`` turned (about their own start) to a heading with a free corridor to
    the goal; entries with no such heading are left out."""
    out = []
    for e in entries:
        h = free_corridor_heading(scenes.sdf(e.scene), e.x, e.z, e.heading, cfg.goal_distance + 0.3, cfg.corridor)
        if h is not None:
            out.append(dataclasses.replace(e, heading=h))
        if len(out) == cfg.num:
            break
    return out


def run_probes(model, text_emb: torch.Tensor, entries: Sequence[Any], scenes, cfg: ProbeConfig, common: dict,
               w_t: float, seed: int, log: Callable[[str], None] = print) -> dict[str, Any]:
    """The obstacle and turned-room probes of a SceneAdapt ``model`` (a :class:`~sceneadapt.stages.SceneAware`)
    at the evaluation's sampling (``common``, ``w_t``), starting from the evaluation entries; ``text_emb``
    ``(1, D)`` is ``cfg.caption``'s generation embedding (zeros: no text)."""
    spec, T = model.grid_spec, int(round(cfg.seconds * model.fps))
    if T > model.max_frames:
        raise InputError("probes.seconds", f"{cfg.seconds} s is more than the model's {model.max_frames} frames")
    cfg.check_inside(spec)

    def sample(grids: torch.Tensor, w_s: float, run_seed: int, keys: dict) -> torch.Tensor:
        B = grids.shape[0]
        with torch.inference_mode():
            x = model.sample(Conditions(text_emb=text_emb.expand(B, -1), scene=grids.to(model.device), **keys), [T] * B,
                             SamplingOptions(w_t=w_t, w_s=w_s, seed=run_seed, **common))
            return model.to_joints(x).cpu()

    def grids_at(ents: Sequence[Any], turn: float = 0.0, sdf_of: Callable = scenes.sdf) -> torch.Tensor:
        """``(B, 1, X, Y, Z)`` local grids at the entries' starts turned by ``turn``, of ``sdf_of(room)``."""
        return torch.stack([spec.grid(sdf_of(e.scene), torch.tensor([e.x, e.z], dtype=torch.float64),
                                      torch.tensor(e.heading + turn, dtype=torch.float64)) for e in ents])[:, None]

    out: dict[str, Any] = {"config": dataclasses.asdict(cfg)}
    starts = probe_starts(entries, scenes, cfg)
    if starts:  # a model without Stage 1 (no CaKey) takes no goal keyframe: it walks where it will
        goal = goal_keyframes(model, len(starts), T, cfg.goal_distance) if model.has_cakey else {}
        out["obstacle"] = obstacle_probe(sample, grids_at(starts), spec, cfg, T, goal, seed)
        out["obstacle"]["starts"] = len(starts)
        log(f"probe: obstacle on the path, {len(starts)} starts with a free corridor")
    turned_from = list(entries[: cfg.num])
    own = grids_at(turned_from)  # the starts' own grids, for the furniture-only and the turned-room probes
    if all(scenes.walls_only_sdf(e.scene) is not None for e in turned_from):  # the embedded world's layout
        bare = grids_at(turned_from, sdf_of=scenes.walls_only_sdf)  # the same rooms without their furniture
        out["furniture_only"] = furniture_only_probe(sample, own, bare, turned_from, scenes, T, cfg.w_s, seed + 2)
        log(f"probe: walls-only grids, {len(turned_from)} starts")
    out["turned_room"] = turned_room_probe(sample, own, grids_at(turned_from, math.pi), T, cfg.w_s, seed + 1)
    log(f"probe: turned room, {len(turned_from)} starts")
    return out


# --------------------------------------------------------------------------- in an evaluation run
PROBE_ROLES = {"obstacle": "probe_obstacle", "turned_room": "probe_turned_room", "furniture_only": "probe_furniture_only",
               "this_vs_other_room": "probe_other_room"}
PROBE_NAMES = {"obstacle": "Obstacle on the path", "turned_room": "Turned room (180° about the start)",
               "furniture_only": "Furniture only: the grid against a walls-only grid of the same room",
               "this_vs_other_room": "This room vs another: D(∅,S) − D(∅,S′), per-clip CFR"}


def evaluation_probes(ev, out) -> list[dict[str, Any]]:
    """The probes of an :class:`~sceneadapt.eval.runner.Evaluation` after its rows ran (records under
    ``out``): the paired D(∅,S) − D(∅,S′) difference when both rows ran, and, when ``probes.enabled``, the
    sampled probes of its SceneAdapt model. Returns report rows ``{"name", "role", "metrics"}`` whose
    metrics are ``{"mean", "ci", "n"}`` cells (the claims read them as they read the method rows)."""
    from sceneadapt.eval.rows import Role
    from sceneadapt.eval.scores import load_record

    r, found = ev.recipe, {}
    by_role = {row.role: row for row in ev.scene_rows}
    this, other = by_role.get(Role.SCENE_TERM), by_role.get(Role.SCENE_TERM_OTHER)
    if this is not None and other is not None:
        recs = [[load_record(out / f["record"]) for f in row.files] for row in (this, other)]
        diff = paired_difference(*recs)
        found["this_vs_other_room"] = {"cfr_diff": diff, "cfr_diff_upper": {**diff, "mean": diff["mean"] + diff["ci"]}}
    sceneadapt = by_role.get(Role.SCENEADAPT)
    if r.probes.enabled and sceneadapt is not None:
        emb = torch.zeros(1, ev.stage0.text_dim)
        if r.probes.caption.strip():
            with torch.inference_mode():
                emb = ev.stage0.encode_text([r.probes.caption]).cpu()
        found.update(run_probes(sceneadapt.model, emb, ev.real.entries, ev.scenes, r.probes, ev.common, r.sampling.w_t,
                                r.protocol.seed, ev.log))
    def cells(measures: dict) -> dict:  # NaN (nothing to measure) is None in results.json, as the rows' cells
        return {m: {c: (x if not isinstance(x, float) or math.isfinite(x) else None) for c, x in v.items()}
                for m, v in measures.items() if isinstance(v, dict) and "mean" in v}

    return [{"name": PROBE_NAMES[k], "role": PROBE_ROLES[k], "w_s": None, "metrics": cells(found[k])}
            for k in PROBE_NAMES if k in found]


PROBE_LABELS = {
    "detour_with_box": "share detouring > detour_m, box on the line", "detour_without_box": "share deviating > detour_m, no box",
    "box_frames": "frames in the box per sample", "box_frames_ws0": "frames in the box per sample, w_s = 0",
    "box_frames_ratio": "box frames: w_s / w_s = 0", "open_side": "share passing on the open side (box shifted either way)",
    "turned_over_90": "share of pairs whose travel turns > 90°", "turn_deg": "mean turn of travel (°)",
    "moving_pairs": "pairs that travel ≥ 0.3 m", "cfr_diff": "paired difference (mean ± 95%)",
    "cfr_diff_upper": "its interval's top", "furniture_frames_full": "share of frames at furniture, full grid",
    "furniture_frames_walls_only": "share of frames at furniture, walls-only grid",
    "furniture_diff": "paired difference, full − walls-only", "furniture_diff_upper": "its interval's top",
}


def probe_table(rows: Sequence[dict]) -> tuple[list[str], list[list[str]]]:
    """(header, body) of the report's probe table: one line per probe measure."""
    body = []
    for row in rows:
        for key, m in row["metrics"].items():
            ci = "" if not m.get("ci") else f" ± {m['ci']:.3f}"
            value = "–" if m.get("mean") is None else f"{m['mean']:.3f}{ci}"
            body.append([row["name"], PROBE_LABELS.get(key, key), value, str(m.get("n", ""))])
    return ["Probe", "Measure", "Value", "n"], body
