"""The scene-aware text-to-motion evaluation set (paper §"Evaluation Dataset", Supplementary §6).

Each entry pairs one HumanML3D test caption with a start pose (world x, z, heading) in a TRUMANS
scene, where the generated clip's first frame is placed:

1. **Frames.** Every ``frame_stride``-th TRUMANS frame (bad frames dropped) gives a pelvis position
   (joint 0, world frame) and its heading (:func:`~sceneadapt.datamodules.trumans_release.body_heading`).
2. **No sitting or lying.** Frames whose pelvis is lower than ``min_root_height`` (default 0.65 m above
   the floor y = 0) are dropped: a standing adult's pelvis is at ~0.8–1.0 m, a seated one at ~0.45–0.6 m,
   a lying one below ~0.3 m. The threshold is an explicit argument (``--min-root-height``).
3. **Clearance.** The pelvis's signed distance to the scene (:class:`~sceneadapt.scene.SDFGrid` built
   from the ``Scene/`` occupancy) is its clearance; only the top ``top_fraction`` (10%) of the remaining
   frames by clearance, over all scenes together, are kept (the paper's kept frames have 0.6–1.0 m).
4. **Captions.** Captions of the HumanML3D ``split`` (test) whose text needs terrain absent from TRUMANS
   are excluded by :data:`EXCLUDED_TERRAIN_PATTERNS` (stairs, climbing, ladders, ramps, slopes, stepping
   up onto things; the Supplementary's examples all match). Then ``num`` captions are drawn: a random
   order of the text ids, one random eligible caption per id per round, so distinct motions come first.
5. **Pairing.** Each drawn caption gets a start frame drawn uniformly from the kept frames.

**Held-out rooms.** ``split_by`` is the TRUMANS DataModule's split rule
(:mod:`sceneadapt.datamodules.trumans_split`, default ``"auto"``). Under a room rule the start frames
(steps 1–3) are taken from the test split's rooms only, so every entry is in a room Stage 2 never trained
in; under a sequence rule (a world of 1–2 rooms) from every room, as before. The file's ``config``
records ``split_by`` and the fractions, its ``summary`` the resolved rule and the rooms used; a file
written before these keys drew from every room, and loading it does not change that.

Everything random comes from one ``numpy.random.default_rng(seed)``: the same inputs and seed give a
byte-identical JSON file (written atomically).
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Collection

import numpy as np
import torch

from sceneadapt.datamodules.hml_index import parse_text_file, read_split
from sceneadapt.datamodules.trumans_release import BODY_JOINTS, TrumansRelease, body_heading
from sceneadapt.datamodules.trumans_split import split_rule
from sceneadapt.errors import InputError
from sceneadapt.io import atomic_write, inside_root

FORMAT = "sceneadapt-evalset"
VERSION = 1

# Captions matching any of these (case-insensitive) need stairs, ladders, slopes or something to
# climb or step onto: terrain TRUMANS rooms do not have (Supplementary §6).
EXCLUDED_TERRAIN_PATTERNS: tuple[str, ...] = (
    r"\b(?:up|down)?stair",  # stair, stairs, staircase, stairway, upstairs, downstairs
    r"\bclimb",  # climb, climbs, climbing, climbed, climber
    r"\bladder",
    r"\bescalator",
    r"\bramps?\b",
    r"\bincline",
    r"\bslope",
    r"\b(?:up|down)hill\b",
    r"\bstep(?:s|ped|ping)?\s+(?:up\s+|down\s+)?(?:onto|on to|up on|off of)\b",
    r"\bstep(?:s|ped|ping)?\s+(?:up|down)\s+(?:a|an|the|some|one|two|three|\d+)\s+(?:step|steps|stair|stairs|level|ledge|platform|box)\b",
)
_EXCLUDED = re.compile("|".join(EXCLUDED_TERRAIN_PATTERNS), re.IGNORECASE)

MIN_ROOT_HEIGHT = 0.65  # m; below this the pelvis is seated or lying (see module docstring)
TOP_FRACTION = 0.10  # Supplementary §6: keep the top 10% of frames by clearance


def needs_terrain(caption: str) -> bool:
    """True when ``caption`` asks for terrain TRUMANS lacks (stairs, climbing, ...)."""
    return _EXCLUDED.search(caption) is not None


@dataclass(frozen=True)
class EvalEntry:
    """One text–scene–start-pose triple. ``x``, ``z`` (m) and ``heading`` (rad, angle about +Y from +Z to
    the forward direction) place the generated clip's canonical frame 0 in the scene's world frame."""

    text_id: str
    caption_index: int  # index among the caption lines of texts/<text_id>.txt
    caption: str
    tokens: str  # the HumanML3D word/POS field
    t_start: float  # caption segment in seconds (0, 0 = the whole clip)
    t_end: float
    scene: str
    x: float
    z: float
    heading: float
    clearance: float  # SDF at the start pelvis (m)
    source_seg: str  # the TRUMANS frame the pose was taken from
    source_frame: int


@dataclass(frozen=True)
class StartPool:
    """The candidate start frames after the root-height and clearance filters (M frames)."""

    scene_index: np.ndarray  # (M,) int
    position: np.ndarray  # (M, 3) pelvis, world frame
    heading: np.ndarray  # (M,)
    clearance: np.ndarray  # (M,) SDF at the pelvis (m)
    frame: np.ndarray  # (M,) index into the release arrays


def standing_frames(release: TrumansRelease, frame_stride: int = 1, min_root_height: float = MIN_ROOT_HEIGHT) -> np.ndarray:
    """Indices of good frames (every ``frame_stride``-th) whose pelvis is at least ``min_root_height`` high."""
    if frame_stride < 1:
        raise InputError("--frame-stride", "must be a positive integer")
    idx = np.arange(0, len(release), frame_stride)
    idx = idx[~release.bad[idx]]
    pelvis_y = np.asarray(release.joints[idx, 0, 1], dtype=np.float64)
    return idx[pelvis_y >= min_root_height]


def start_pool(
    release: TrumansRelease,
    *,
    frame_stride: int = 1,
    min_root_height: float = MIN_ROOT_HEIGHT,
    top_fraction: float = TOP_FRACTION,
    rooms: Collection[str] | None = None,
) -> tuple[StartPool, dict]:
    """Steps 1–3 of the module docstring: the kept start frames and a summary of the filtering; with
    ``rooms``, only frames recorded in those rooms (the top fraction is then of theirs)."""
    if not 0.0 < top_fraction <= 1.0:
        raise InputError("--top-fraction", f"must be in (0, 1], got {top_fraction}")
    idx = standing_frames(release, frame_stride, min_root_height)
    if rooms is not None:
        wanted = np.isin(np.asarray(release.scene_list, dtype=object), list(rooms))
        idx = idx[wanted[release.scene_flag[idx]]]
    if idx.size == 0:
        where = "" if rooms is None else f" in the rooms {', '.join(sorted(rooms))}"
        raise InputError(release.root, f"no standing frames (pelvis >= {min_root_height} m){where} to take start poses from")
    pelvis = np.asarray(release.joints[idx, 0], dtype=np.float64)  # (M, 3); fancy indexing reads the mmap
    clearance = np.empty(idx.size)
    for s in np.unique(release.scene_flag[idx]):
        sel = release.scene_flag[idx] == s
        sdf = release.sdf(release.scene_list[int(s)])
        clearance[sel] = sdf.query(torch.from_numpy(pelvis[sel]).float()).double().numpy()
    keep_n = max(1, int(np.ceil(top_fraction * idx.size)))
    # stable sort on (-clearance, frame index): ties resolve the same way on every run
    order = np.lexsort((idx, -clearance))[:keep_n]
    order.sort()
    pool = StartPool(
        scene_index=release.scene_flag[idx[order]].astype(np.int64),
        position=pelvis[order],
        heading=body_heading(np.asarray(release.joints[idx[order], :BODY_JOINTS])),
        clearance=clearance[order],
        frame=idx[order],
    )
    summary = {
        "standing_frames": int(idx.size),
        "kept_frames": int(keep_n),
        "clearance_min_m": round(float(pool.clearance.min()), 6),
        "clearance_max_m": round(float(pool.clearance.max()), 6),
        "standing_clearance_median_m": round(float(np.median(clearance)), 6),
    }
    return pool, summary


@dataclass(frozen=True)
class Caption:
    text_id: str
    caption_index: int
    caption: str
    tokens: str
    t_start: float
    t_end: float


def read_split_captions(hml_root: str | Path, split: str = "test") -> list[Caption]:
    """All captions of the ids listed in ``<hml_root>/<split>.txt`` (``texts/<id>.txt`` lines
    ``caption#tokens#start#end``, docs/facts.md §1.5), in file order."""
    hml_root = Path(hml_root)
    out: list[Caption] = []
    for text_id in read_split(hml_root, split):
        for i, (caption, tokens, t0, t1) in enumerate(parse_text_file(inside_root(hml_root, f"texts/{text_id}.txt"))):
            out.append(Caption(text_id, i, caption, tokens, t0, t1))
    return out


def draw_captions(captions: list[Caption], num: int | None, rng: np.random.Generator) -> list[Caption]:
    """Step 4: ``num`` captions (all when None), distinct text ids first (round-robin over a random id order)."""
    by_id: dict[str, list[Caption]] = {}
    for c in captions:
        by_id.setdefault(c.text_id, []).append(c)
    ids = sorted(by_id)
    order = [ids[i] for i in rng.permutation(len(ids))]
    pools = {i: [by_id[i][k] for k in rng.permutation(len(by_id[i]))] for i in order}
    total = len(captions) if num is None else min(num, len(captions))
    drawn: list[Caption] = []
    rnd = 0
    while len(drawn) < total:
        for text_id in order:
            if rnd < len(pools[text_id]):
                drawn.append(pools[text_id][rnd])
                if len(drawn) == total:
                    break
        rnd += 1
    return drawn


def build_evalset(
    humanml3d_root: str | Path,
    trumans_root: str | Path,
    *,
    num: int | None = None,
    seed: int = 0,
    split: str = "test",
    frame_stride: int = 1,
    min_root_height: float = MIN_ROOT_HEIGHT,
    top_fraction: float = TOP_FRACTION,
    joints_file: str = "human_joints.npy",
    split_by: str = "auto",
    val_fraction: float = 0.05,
    test_fraction: float = 0.05,
) -> dict:
    """The evaluation set as a JSON-ready dict: ``config``, ``summary`` and ``entries`` (list of
    :class:`EvalEntry` dicts). See the module docstring for the steps; ``split_by``, ``val_fraction`` and
    ``test_fraction`` must be the Stage 2 data's (:class:`~sceneadapt.datamodules.TrumansDataModule`); under a
    room rule the start poses are drawn in the rooms of ``split``."""
    if num is not None and num < 1:
        raise InputError("--num", f"must be a positive integer, got {num}")
    release = TrumansRelease.open(trumans_root, joints_file)
    rule = split_rule(release.root, release.scene_list, split_by, val_fraction, test_fraction)
    # under a room rule the start poses come from the rooms of the captions' split: a test set from the held-out
    # test rooms, a val set (for tuning) from the val rooms, never the ones the report is judged on
    rooms = rule.rooms_of(split) if rule.by == "room" else None
    if rooms is not None and not rooms:
        raise InputError(release.root, f"the room split ({rule.source}) has no {split} room to take start poses from")
    pool, summary = start_pool(release, frame_stride=frame_stride, min_root_height=min_root_height, top_fraction=top_fraction,
                               rooms=rooms)
    summary["split"] = {"by": rule.by, "source": rule.source, "rooms": rooms if rooms is not None else list(release.scene_list)}
    captions = read_split_captions(humanml3d_root, split)
    eligible = [c for c in captions if c.caption and not needs_terrain(c.caption)]
    if not eligible:
        raise InputError(Path(humanml3d_root) / f"{split}.txt", "no captions left after the terrain exclusion")
    rng = np.random.default_rng(seed)
    drawn = draw_captions(eligible, num, rng)
    starts = rng.integers(0, len(pool.frame), size=len(drawn))
    entries = []
    for c, k in zip(drawn, starts):
        f = int(pool.frame[k])
        entries.append(asdict(EvalEntry(
            text_id=c.text_id, caption_index=c.caption_index, caption=c.caption, tokens=c.tokens,
            t_start=c.t_start, t_end=c.t_end, scene=release.scene_list[int(pool.scene_index[k])],
            x=round(float(pool.position[k, 0]), 6), z=round(float(pool.position[k, 2]), 6),
            heading=round(float(pool.heading[k]), 6), clearance=round(float(pool.clearance[k]), 6),
            source_seg=str(release.seg_name[f]), source_frame=int(release.frame_id[f]),
        )))
    summary.update(captions=len(captions), excluded_terrain_captions=len(captions) - len(eligible), entries=len(entries))
    config = dict(seed=seed, num=num, split=split, frame_stride=frame_stride, min_root_height=min_root_height,
                  top_fraction=top_fraction, joints_file=joints_file, excluded_patterns=list(EXCLUDED_TERRAIN_PATTERNS),
                  split_by=split_by, val_fraction=val_fraction, test_fraction=test_fraction)
    return {"format": FORMAT, "version": VERSION, "config": config, "summary": summary, "entries": entries}


def write_evalset(path: str | Path, evalset: dict) -> None:
    """Write atomically as JSON (sorted keys, so equal sets give byte-identical files)."""
    with atomic_write(path, "w") as f:
        json.dump(evalset, f, indent=1, sort_keys=True)
        f.write("\n")


def evalset_split(path: str | Path) -> dict:
    """The split rule a file's entries were drawn under: ``split_by``, ``val_fraction``, ``test_fraction``
    from its ``config``; ``{}`` for a file written before they were recorded (or no readable file)."""
    try:
        config = json.loads(Path(path).read_text(encoding="utf-8")).get("config", {})
    except (OSError, ValueError, AttributeError):
        return {}
    return {k: config[k] for k in ("split_by", "val_fraction", "test_fraction") if k in config}


def load_evalset(path: str | Path) -> list[EvalEntry]:
    """Read a file written by :func:`write_evalset`; a malformed file raises :class:`InputError`."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "evaluation set not found")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(path, f"not valid JSON ({e})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(path, f"not a {FORMAT} file")
    if data.get("version") != VERSION:
        raise InputError(path, f"version {data.get('version')} is not supported (expected {VERSION})")
    fields = set(EvalEntry.__dataclass_fields__)
    out = []
    for i, e in enumerate(data.get("entries", [])):
        if not isinstance(e, dict) or set(e) != fields:
            raise InputError(path, f"entry {i} does not have the fields {sorted(fields)}")
        out.append(EvalEntry(**e))
    return out


