"""The embedded world's room layouts as data: ``trumans/room_layout.json`` beside the release files.

Real TRUMANS has no such file (:func:`load_room_layout` returns ``None`` there); for the embedded world it
says, per room, the interior (rectangles whose union is the walkable floor) and every furniture piece
(kind, centre, yaw, world x/z footprint box, height). With it a colliding frame can be attributed to
furniture or to the walls (:func:`near_furniture`), and a walls-only grid built (:func:`walls_only`).

Also here, shared by the writer, its tests and ``benchmarks/bench_world.py``: what a *walk* of a written
sequence is (:func:`walk_segments`) and whether its straight start->goal line is blocked
(:func:`line_blocked`).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sceneadapt.io import atomic_write

LAYOUT_FILE = "room_layout.json"
LAYOUT_VERSION = 1
BODY_RADIUS = 0.3  # m: a walking body's half width; a straight line closer than this to geometry is blocked


@dataclass(frozen=True)
class FurniturePiece:
    """One piece: ``box`` is its world footprint ``(x0, z0, x1, z1)`` (m), ``height`` its top (m)."""

    kind: str
    x: float
    z: float
    yaw: float
    box: tuple[float, float, float, float]
    height: float
    free_standing: bool


@dataclass(frozen=True)
class RoomLayout:
    """A room: ``interior`` rectangles ``(x0, z0, x1, z1)`` whose union is the floor inside the walls."""

    name: str
    shape: str  # "rect", "offset" or "L"
    interior: tuple[tuple[float, float, float, float], ...]
    furniture: tuple[FurniturePiece, ...]

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "RoomLayout":
        pieces = tuple(FurniturePiece(**{**p, "box": tuple(p["box"])}) for p in d["furniture"])
        return cls(d["name"], d["shape"], tuple(tuple(r) for r in d["interior"]), pieces)


def write_room_layout(trumans_root: str | Path, rooms: list[RoomLayout]) -> Path:
    """Write ``<trumans_root>/room_layout.json`` atomically (sorted keys: the same bytes per seed)."""
    path = Path(trumans_root) / LAYOUT_FILE
    doc = {"version": LAYOUT_VERSION, "rooms": [r.to_dict() for r in rooms]}
    with atomic_write(path, "w") as f:
        f.write(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    return path


def load_room_layout(trumans_root: str | Path) -> dict[str, RoomLayout] | None:
    """The layouts by room name, or ``None`` when the release has no sidecar (real TRUMANS, older worlds)."""
    path = Path(trumans_root) / LAYOUT_FILE
    if not path.is_file():
        return None
    doc = json.loads(path.read_text())
    return {d["name"]: RoomLayout.from_dict(d) for d in doc["rooms"]}


def near_furniture(room: RoomLayout, points: np.ndarray, margin: float = 0.05) -> np.ndarray:
    """``points`` (N, 3) world (x, y, z) -> (N,) bool: inside a piece's footprint grown by ``margin`` and
    below its height plus ``margin``."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    hit = np.zeros(len(p), dtype=bool)
    for f in room.furniture:
        x0, z0, x1, z1 = f.box
        hit |= ((p[:, 0] >= x0 - margin) & (p[:, 0] <= x1 + margin) & (p[:, 2] >= z0 - margin)
                & (p[:, 2] <= z1 + margin) & (p[:, 1] <= f.height + margin))
    return hit


def walls_only(occupancy: np.ndarray, origin: np.ndarray, spacing: float, room: RoomLayout,
               margin: float = 0.02) -> np.ndarray:
    """Occupancy (X, Y, Z) with every furniture piece's voxels cleared (footprint grown by ``margin``,
    all heights): what the room's walls alone occupy. ``origin`` (3,) is cell (0, 0, 0)'s centre."""
    out = occupancy.copy()
    o = np.asarray(origin, dtype=np.float64)
    for f in room.furniture:
        x0, z0, x1, z1 = f.box
        i0, i1 = (int(np.floor((v - o[0]) / spacing)) for v in (x0 - margin, x1 + margin))
        k0, k1 = (int(np.floor((v - o[2]) / spacing)) for v in (z0 - margin, z1 + margin))
        out[max(i0, 0):max(i1 + 2, 0), :, max(k0, 0):max(k1 + 2, 0)] = False
    # pieces stand inside the interior, so clearing their columns never opens a wall
    return out


def line_blocked(cmap, a: np.ndarray, b: np.ndarray, radius: float = BODY_RADIUS) -> bool:
    """Does the straight segment a -> b (each (2,) x/z) pass within ``radius`` of geometry?
    ``cmap``: the room's :class:`~sceneadapt.datamodules.synthetic.paths.ClearanceMap`."""
    n = max(2, int(np.ceil(np.linalg.norm(np.asarray(b) - a) / 0.04)))
    pts = np.asarray(a) + (np.asarray(b) - a) * np.linspace(0.0, 1.0, n)[:, None]
    return bool((cmap.at(pts) < radius).any())


def walk_segments(root_xz: np.ndarray, fps: float = 30.0, still: float = 0.05,
                  min_length: float = 0.5) -> list[tuple[int, int]]:
    """The walks of one sequence: ``root_xz`` (T, 2) -> ``[(start, end), ...]`` frame pairs between which
    the root moves (speed > ``still`` m/s) and ends at least ``min_length`` m from where it started."""
    speed = np.linalg.norm(np.diff(root_xz, axis=0), axis=-1) * fps
    moving = np.concatenate([[False], speed > still, [False]])
    edges = np.flatnonzero(np.diff(moving.astype(np.int8)))
    out = []
    for s, e in zip(edges[::2], edges[1::2]):  # moving over frames [s, e)
        if np.linalg.norm(root_xz[e] - root_xz[s]) >= min_length:
            out.append((int(s), int(e)))
    return out
