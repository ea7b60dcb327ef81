"""Procedural rooms for the scene-motion corpus: four walls inside the TRUMANS scene volume
(x in [-3, 3], z in [-4, 4], docs/facts.md §4.1) and furniture (tables with chairs, beds, sofas,
shelves, single chairs, pillars) built from watertight trimesh primitives.

Pieces stand on the floor (y = 0); the floor itself is not geometry (feet stand on it, and an
occupied floor layer would make every planted foot a "collision"). Furniture footprints are kept
``GAP`` apart so a body fits between them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

WALL_HEIGHT, WALL_THICK = 2.4, 0.10
GAP = 0.75  # free space kept between footprints (m): a 0.3 m body radius each side plus margin
MAX_HALF_X, MAX_HALF_Z = 2.85, 3.85  # interior half extents that keep the walls inside the grid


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
    w, d, h = rng.uniform(0.9, 1.6), rng.uniform(0.6, 0.9), rng.uniform(0.70, 0.76)
    parts = [_box((w, 0.04, d), (0, h - 0.02, 0))]
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(_cylinder(0.03, h - 0.04, (sx * (w / 2 - 0.06), (h - 0.04) / 2, sz * (d / 2 - 0.06))))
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
    s, seat_h = 0.44, 0.45
    parts = [_box((s, 0.04, s), (0, seat_h, 0)), _box((s, 0.46, 0.04), (0, seat_h + 0.25, -s / 2 + 0.02))]
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(_cylinder(0.02, seat_h - 0.02, (sx * (s / 2 - 0.03), (seat_h - 0.02) / 2, sz * (s / 2 - 0.03))))
    return Piece("chair", parts, (s / 2, s / 2), False)


def bed(rng) -> Piece:
    w, l = rng.uniform(1.0, 1.7), rng.uniform(1.9, 2.1)
    parts = [_box((w, 0.5, l), (0, 0.25, 0)), _box((w, 1.0, 0.08), (0, 0.5, -l / 2 + 0.04))]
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


def pillar(rng) -> Piece:
    r = rng.uniform(0.15, 0.25)
    return Piece("pillar", [_cylinder(r, WALL_HEIGHT, (0, WALL_HEIGHT / 2, 0))], (r, r), False)


BUILDERS = {"table": table, "bed": bed, "sofa": sofa, "shelf": shelf, "chair": chair, "pillar": pillar}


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


def make_room(rng: np.random.Generator, name: str, n_furniture: tuple[int, int] = (4, 7)) -> Room:
    """A random room: walls plus ``n_furniture`` pieces placed without overlapping (``GAP`` apart)."""
    hx, hz = rng.uniform(2.2, MAX_HALF_X), rng.uniform(2.8, MAX_HALF_Z)
    room = Room(name, (hx, hz))
    t, H = WALL_THICK, WALL_HEIGHT
    room.parts += [_box((2 * hx + 2 * t, H, t), (0, H / 2, s * (hz + t / 2))) for s in (-1, 1)]
    room.parts += [_box((t, H, 2 * hz), (s * (hx + t / 2), H / 2, 0)) for s in (-1, 1)]
    kinds = ["table", "sofa", "bed", "shelf", "pillar", "chair", "shelf", "table", "pillar"]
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
