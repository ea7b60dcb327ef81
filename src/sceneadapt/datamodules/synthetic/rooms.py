"""Procedural rooms for the scene-motion corpus: a closed room inside the TRUMANS scene volume
(x in [-3, 3], z in [-4, 4], docs/facts.md §4.1) and furniture (tables with chairs, desks, beds, sofas,
shelves, cabinets, single chairs, pillars) built from watertight trimesh primitives.

Geometry a body can really hit (the collision metrics count a joint more than δ = 2 cm inside):

* **Walls are solid to the edge of the scene volume**: everything between the room's interior and the
  grid's x/z faces is wall (15-80 cm thick), and the SDF treats beyond the grid as solid too
  (:mod:`sceneadapt.datamodules.trumans_release`), so a body that walks out of the room is inside
  geometry for as long as it stays out.
* **Furniture is solid volumes**: beds, sofas, shelves and cabinets are blocks to the floor; desks
  stand on solid drawer pedestals; tables and chairs have 8 cm tops and seats (deepest SDF −4 cm),
  aprons and square legs, so walking into one registers at δ = 2 cm.

Pieces stand on the floor (y = 0); the floor itself is not geometry (feet stand on it, and an
occupied floor layer would make every planted foot a "collision"). Furniture footprints are kept
``GAP`` apart so a body fits between them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

WALL_HEIGHT = 2.4
VOLUME_HALF_X, VOLUME_HALF_Z = 3.0, 4.0  # the TRUMANS scene volume the walls fill up to
GAP = 0.75  # free space kept between footprints (m): a 0.3 m body radius each side plus margin
# Interior half extents (m) and furniture counts: sized so that real text-driven motion started at the
# evaluation start poses collides on 25-40% of its frames, as MDM's does in TRUMANS rooms (~30%, the
# paper's Table 1); measured in benchmarks/RESULTS.md ("Embedded world: collisions"). The upper
# bounds keep walls at least 15 cm thick inside the scene grid.
ROOM_HALF_X, ROOM_HALF_Z = (1.35, 1.9), (1.75, 2.5)
FURNITURE_COUNT = (6, 9)
BOARD = 0.08  # table tops, desk tops and chair seats: deep enough (SDF -4 cm) to count at δ = 2 cm


def _box(extents, centre) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(centre))


def _cylinder(radius: float, height: float, centre) -> trimesh.Trimesh:
    T = trimesh.transformations.translation_matrix(centre) @ trimesh.transformations.rotation_matrix(
        np.pi / 2, [1, 0, 0])  # trimesh cylinders run along Z; stand them up along Y
    return trimesh.creation.cylinder(radius=radius, height=height, sections=24, transform=T)


@dataclass
class Piece:
    """A furniture item in its local frame (centred on the origin, front facing +Z) and its
    axis-aligned footprint half sizes (hx, hz) before rotation."""

    kind: str
    parts: list
    half: tuple[float, float]
    against_wall: bool


def table(rng) -> Piece:
    w, d, h = rng.uniform(0.9, 1.6), rng.uniform(0.6, 0.9), rng.uniform(0.72, 0.78)
    parts = [_box((w, BOARD, d), (0, h - BOARD / 2, 0))]
    apron_y = h - BOARD - 0.06  # a 12 cm frame under the top, at knee-to-thigh height
    for sz in (-1, 1):
        parts.append(_box((w - 0.1, 0.12, 0.05), (0, apron_y, sz * (d / 2 - 0.05))))
    for sx in (-1, 1):
        parts.append(_box((0.05, 0.12, d - 0.1), (sx * (w / 2 - 0.05), apron_y, 0)))
        for sz in (-1, 1):
            parts.append(_box((0.07, h - BOARD, 0.07), (sx * (w / 2 - 0.06), (h - BOARD) / 2, sz * (d / 2 - 0.06))))
    hx, hz = w / 2, d / 2
    for sz in (-1, 1):  # chairs tucked along both long sides
        if rng.random() < 0.8:
            c = chair(rng).parts
            rot = trimesh.transformations.rotation_matrix(0.0 if sz < 0 else np.pi, [0, 1, 0])
            shift = trimesh.transformations.translation_matrix((rng.uniform(-w / 4, w / 4), 0, sz * (d / 2 + 0.12)))
            parts += [p.copy().apply_transform(shift @ rot) for p in c]
            hz = d / 2 + 0.12 + 0.26
    return Piece("table", parts, (hx, hz), False)


def chair(rng) -> Piece:
    s, seat_h = 0.46, 0.47
    parts = [_box((s, BOARD, s), (0, seat_h - BOARD / 2, 0)), _box((s, 0.46, 0.07), (0, seat_h + 0.23, -s / 2 + 0.035))]
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(_box((0.05, seat_h - BOARD, 0.05), (sx * (s / 2 - 0.03), (seat_h - BOARD) / 2, sz * (s / 2 - 0.03))))
    return Piece("chair", parts, (s / 2, s / 2), False)


def bed(rng) -> Piece:
    w, l = rng.uniform(1.0, 1.7), rng.uniform(1.9, 2.1)
    parts = [_box((w, 0.5, l), (0, 0.25, 0)), _box((w, 1.0, 0.12), (0, 0.5, -l / 2 + 0.06))]
    return Piece("bed", parts, (w / 2, l / 2), True)


def sofa(rng) -> Piece:
    w, d = rng.uniform(1.6, 2.3), rng.uniform(0.8, 0.95)
    parts = [_box((w, 0.42, d), (0, 0.21, 0)), _box((w, 0.45, 0.2), (0, 0.42 + 0.22, -d / 2 + 0.1))]
    for sx in (-1, 1):
        parts.append(_box((0.2, 0.22, d), (sx * (w / 2 - 0.1), 0.42 + 0.11, 0)))
    return Piece("sofa", parts, (w / 2, d / 2), True)


def shelf(rng) -> Piece:
    w, h, d = rng.uniform(0.8, 1.6), rng.uniform(1.6, 2.0), rng.uniform(0.3, 0.42)
    return Piece("shelf", [_box((w, h, d), (0, h / 2, 0))], (w / 2, d / 2), True)


def cabinet(rng) -> Piece:
    w, h, d = rng.uniform(0.6, 1.4), rng.uniform(0.8, 1.1), rng.uniform(0.45, 0.6)
    return Piece("cabinet", [_box((w, h, d), (0, h / 2, 0))], (w / 2, d / 2), True)


def desk(rng) -> Piece:
    """A desk on two solid drawer pedestals (a body cannot walk through it below the top either)."""
    w, d, h = rng.uniform(1.2, 1.8), rng.uniform(0.6, 0.8), rng.uniform(0.72, 0.78)
    parts = [_box((w, BOARD, d), (0, h - BOARD / 2, 0))]
    for sx in (-1, 1):
        parts.append(_box((0.4, h - BOARD, d - 0.04), (sx * (w / 2 - 0.2), (h - BOARD) / 2, 0)))
    return Piece("desk", parts, (w / 2, d / 2), True)


def pillar(rng) -> Piece:
    r = rng.uniform(0.15, 0.25)
    return Piece("pillar", [_cylinder(r, WALL_HEIGHT, (0, WALL_HEIGHT / 2, 0))], (r, r), False)


BUILDERS = {"table": table, "bed": bed, "sofa": sofa, "shelf": shelf, "chair": chair, "pillar": pillar,
            "cabinet": cabinet, "desk": desk}


@dataclass
class Room:
    """A room: ``parts`` (walls + furniture, world frame, Y-up) and what was placed where."""

    name: str
    half_extent: tuple[float, float]
    parts: list = field(default_factory=list)
    furniture: list = field(default_factory=list)  # (kind, centre_x, centre_z, yaw)

    def mesh(self) -> trimesh.Trimesh:
        """All parts in one mesh (``Scene_mesh/<name>.obj``)."""
        return trimesh.util.concatenate(self.parts)


def walls(hx: float, hz: float) -> list[trimesh.Trimesh]:
    """Solid walls filling the scene volume around an interior of half extents (hx, hz), 10 cm past
    its edge (the voxeliser then sees them reach the grid's faces)."""
    X, Z, H = VOLUME_HALF_X + 0.1, VOLUME_HALF_Z + 0.1, WALL_HEIGHT
    out = [_box((2 * X, H, Z - hz), (0, H / 2, s * (hz + Z) / 2)) for s in (-1, 1)]
    return out + [_box((X - hx, H, 2 * hz), (s * (hx + X) / 2, H / 2, 0)) for s in (-1, 1)]


FURNITURE_KINDS = ("table", "sofa", "bed", "shelf", "pillar", "chair", "shelf", "table", "pillar", "cabinet", "desk",
                   "cabinet")


def make_room(rng: np.random.Generator, name: str, n_furniture: tuple[int, int] = FURNITURE_COUNT) -> Room:
    """A random room: walls plus ``n_furniture`` pieces placed without overlapping (``GAP`` apart)."""
    hx, hz = rng.uniform(*ROOM_HALF_X), rng.uniform(*ROOM_HALF_Z)
    room = Room(name, (hx, hz))
    room.parts += walls(hx, hz)
    kinds = FURNITURE_KINDS
    want = int(rng.integers(n_furniture[0], n_furniture[1] + 1))
    order = [kinds[i] for i in rng.permutation(len(kinds))][:want]
    rects: list[tuple[float, float, float, float]] = []  # placed footprints (x0, z0, x1, z1)
    for kind in order:
        piece = BUILDERS[kind](rng)
        for _ in range(40):
            yaw = float(rng.integers(4)) * np.pi / 2
            ex, ez = (piece.half if yaw % np.pi == 0 else piece.half[::-1])
            if piece.against_wall:  # back to a random wall, facing into the room
                wall = int(rng.integers(4))
                yaw = (0.0, np.pi, np.pi / 2, -np.pi / 2)[wall]
                ex, ez = piece.half if wall < 2 else piece.half[::-1]
                along = rng.uniform(-1, 1)
                cx, cz = [(along * (hx - ex), -hz + ez), (along * (hx - ex), hz - ez),
                          (-hx + ex, along * (hz - ez)), (hx - ex, along * (hz - ez))][wall]
            else:
                if hx - ex - GAP <= 0 or hz - ez - GAP <= 0:
                    break
                cx, cz = rng.uniform(-(hx - ex - GAP), hx - ex - GAP), rng.uniform(-(hz - ez - GAP), hz - ez - GAP)
            r = (cx - ex, cz - ez, cx + ex, cz + ez)
            if all(r[2] + GAP <= q[0] or q[2] + GAP <= r[0] or r[3] + GAP <= q[1] or q[3] + GAP <= r[1] for q in rects):
                M = trimesh.transformations.translation_matrix((cx, 0, cz)) @ trimesh.transformations.rotation_matrix(yaw, [0, 1, 0])
                room.parts += [p.copy().apply_transform(M) for p in piece.parts]
                room.furniture.append((kind, float(cx), float(cz), float(yaw)))
                rects.append(r)
                break
    return room
