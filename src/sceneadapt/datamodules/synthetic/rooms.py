"""Procedural rooms for the scene-motion corpus: a closed room inside the TRUMANS scene volume
(x in [-3, 3], z in [-4, 4], docs/facts.md §4.1) and furniture (tables with chairs, desks, beds, sofas,
shelves, cabinets, kitchen islands, single chairs, pillars) built from watertight trimesh primitives.

Geometry a body can really hit (the collision metrics count a joint more than δ = 2 cm inside):

* **Walls are solid to the edge of the scene volume**: everything between the room's interior and the
  grid's x/z faces is wall (15-80 cm thick), and the SDF treats beyond the grid as solid too
  (:mod:`sceneadapt.datamodules.trumans_release`), so a body that walks out of the room is inside
  geometry for as long as it stays out.
* **Furniture is solid volumes**: beds, sofas, shelves, cabinets and islands are blocks to the floor; desks
  stand on solid drawer pedestals; tables and chairs have 8 cm tops and seats (deepest SDF −4 cm),
  aprons and square legs, so walking into one registers at δ = 2 cm.

Pieces stand on the floor (y = 0); the floor itself is not geometry (feet stand on it, and an
occupied floor layer would make every planted foot a "collision").

Rooms vary (:func:`draw_interior`): centred rectangles of any size the volume holds, off-centre
rectangles, and L-shapes (a solid block filling one corner). At least half of a room's pieces stand
free in the walkable area, ``FREE_GAP`` from walls and other pieces, so that walks must go around
them; the rest stand with their backs to a wall, ``GAP`` apart. Every requested piece is placed, or
the room is drawn again (:func:`make_room`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy import ndimage

from sceneadapt.datamodules.synthetic.layout import FurniturePiece, RoomLayout
from sceneadapt.errors import InputError

WALL_HEIGHT = 2.4
VOLUME_HALF_X, VOLUME_HALF_Z = 3.0, 4.0  # the TRUMANS scene volume the walls fill up to
MIN_WALL = 0.15  # walls stay at least this thick inside the scene grid
GAP = 0.75  # m between wall pieces' footprints: a 0.3 m body radius each side plus margin
FREE_GAP = 0.92  # m around a free-standing piece: wider than the planner's 2 x 0.45 m corridor
NOOK = 0.3  # m: after a third of the tries a free piece may stand this close to one wall (walks pass on 3 sides)
# Interior sizes (m) and furniture density: tuned so that real text-driven motion started at the evaluation
# start poses collides on 25-40% of its frames, as MDM's does in TRUMANS rooms (~30%, the paper's Table 1),
# with furniture in at least a third of those frames (benchmarks/bench_world.py, docs/scene.md). Walks from those
# poses often leave the room, and every frame out there is wall: deep shelves and cabinets (45-70 cm) line the
# walls, so a walk out meets furniture first, and free pieces are mostly solid (islands, cabinets, shelves):
# a table's legs and top let most joints through.
ROOM_WIDTH, ROOM_DEPTH = (3.0, 5.0), (3.6, 6.8)  # the volume holds up to 5.7 x 7.7
SHAPES, SHAPE_P = ("rect", "offset", "L"), (0.2, 0.35, 0.45)
M2_PER_PIECE = (3.2, 5.0)  # floor area per requested piece (m²): the count scales with the room
ROOM_DRAWS, PLACE_TRIES = 80, 300
FREE_KINDS = ("island", "island", "table", "desk", "cabinet", "shelf", "chair", "pillar", "sofa")
WALL_KINDS = ("bed", "sofa", "shelf", "cabinet", "desk", "shelf", "cabinet")
CELL = 0.05  # the floor raster that placement and the layout check use (m)
BOARD = 0.08  # table tops, desk tops and chair seats: deep enough (SDF -4 cm) to count at δ = 2 cm


# what the sequence writer needs of a room (datamodules/synthetic/writer_trumans.py)
PLAN_RADIUS = 0.45  # m: body half-width plus the stride reach ahead of the pelvis
OPEN_CLEARANCE = 0.65  # m: where sequences start and goals in the open lie
MIN_OPEN_M2 = 0.4  # floor that open (40 lattice points at 10 cm): less and planning fails; the room is redrawn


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
    w, h, d = rng.uniform(1.2, 2.4), rng.uniform(1.8, 2.1), rng.uniform(0.45, 0.65)
    return Piece("shelf", [_box((w, h, d), (0, h / 2, 0))], (w / 2, d / 2), True)


def cabinet(rng) -> Piece:
    w, h, d = rng.uniform(1.0, 2.0), rng.uniform(0.9, 1.1), rng.uniform(0.55, 0.7)
    return Piece("cabinet", [_box((w, h, d), (0, h / 2, 0))], (w / 2, d / 2), True)


def desk(rng) -> Piece:
    """A desk on two solid drawer pedestals (a body cannot walk through it below the top either)."""
    w, d, h = rng.uniform(1.2, 1.8), rng.uniform(0.6, 0.8), rng.uniform(0.72, 0.78)
    parts = [_box((w, BOARD, d), (0, h - BOARD / 2, 0))]
    for sx in (-1, 1):
        parts.append(_box((0.4, h - BOARD, d - 0.04), (sx * (w / 2 - 0.2), (h - BOARD) / 2, 0)))
    return Piece("desk", parts, (w / 2, d / 2), True)


def island(rng) -> Piece:
    """A kitchen island: a solid counter block to the floor at hip height (a walk into it meets it with
    every leg joint; a table's legs and top let most joints through)."""
    w, d, h = rng.uniform(1.0, 1.8), rng.uniform(0.6, 0.9), rng.uniform(0.88, 0.95)
    return Piece("island", [_box((w, h, d), (0, h / 2, 0))], (w / 2, d / 2), False)


def pillar(rng) -> Piece:
    r = rng.uniform(0.15, 0.25)
    return Piece("pillar", [_cylinder(r, WALL_HEIGHT, (0, WALL_HEIGHT / 2, 0))], (r, r), False)


BUILDERS = {"table": table, "bed": bed, "sofa": sofa, "shelf": shelf, "chair": chair, "pillar": pillar,
            "cabinet": cabinet, "desk": desk, "island": island}




Rect = tuple[float, float, float, float]  # (x0, z0, x1, z1), world metres


@dataclass
class Room:
    """A room: ``parts`` (walls + furniture, world frame, Y-up) and its layout (interior, pieces)."""

    name: str
    shape: str
    interior: tuple[Rect, ...]
    parts: list = field(default_factory=list)
    pieces: list[FurniturePiece] = field(default_factory=list)

    def mesh(self) -> trimesh.Trimesh:
        """All parts in one mesh (``Scene_mesh/<name>.obj``)."""
        return trimesh.util.concatenate(self.parts)

    def layout(self) -> RoomLayout:
        """What ``trumans/room_layout.json`` records of it."""
        return RoomLayout(self.name, self.shape, self.interior, tuple(self.pieces))


def draw_interior(rng: np.random.Generator) -> tuple[str, tuple[Rect, ...]]:
    """A shape and the rectangles whose union is the interior: a centred rectangle, an off-centre one, or
    an L (a rectangle, itself off-centre, with a solid block of 30-50% of each side in one corner)."""
    shape = SHAPES[int(rng.choice(len(SHAPES), p=SHAPE_P))]
    mx, mz = VOLUME_HALF_X - MIN_WALL, VOLUME_HALF_Z - MIN_WALL
    w, d = rng.uniform(*ROOM_WIDTH), rng.uniform(*ROOM_DEPTH)
    cx = cz = 0.0
    if shape != "rect":
        if shape == "offset":  # leave room to shift: at most 85% of the volume each way
            w, d = min(w, 1.7 * mx), min(d, 1.7 * mz)
        cx, cz = rng.uniform(-(mx - w / 2), mx - w / 2), rng.uniform(-(mz - d / 2), mz - d / 2)
    x0, z0, x1, z1 = cx - w / 2, cz - d / 2, cx + w / 2, cz + d / 2
    if shape != "L":
        return shape, ((x0, z0, x1, z1),)
    bx, bz = rng.uniform(0.3, 0.5) * w, rng.uniform(0.3, 0.5) * d
    right, far = rng.random() < 0.5, rng.random() < 0.5  # the corner the block fills
    zb = z1 - bz if far else z0 + bz
    main = (x0, z0, x1, zb) if far else (x0, zb, x1, z1)
    wing = ((x0, zb, x1 - bx, z1) if right else (x0 + bx, zb, x1, z1)) if far else \
        ((x0, z0, x1 - bx, zb) if right else (x0 + bx, z0, x1, zb))
    return "L", (main, wing)


def walls(interior: tuple[Rect, ...]) -> list[trimesh.Trimesh]:
    """Solid boxes filling the scene volume (10 cm past its faces, so the voxeliser sees them reach the
    grid's faces) everywhere outside the interior rectangles: the cells of their edges' grid."""
    X, Z, H = VOLUME_HALF_X + 0.1, VOLUME_HALF_Z + 0.1, WALL_HEIGHT
    xs = sorted({-X, X, *(r[0] for r in interior), *(r[2] for r in interior)})
    zs = sorted({-Z, Z, *(r[1] for r in interior), *(r[3] for r in interior)})
    out = []
    for a, b in zip(xs[:-1], xs[1:]):
        for c, e in zip(zs[:-1], zs[1:]):
            mx, mz = (a + b) / 2, (c + e) / 2
            if not any(r[0] < mx < r[2] and r[1] < mz < r[3] for r in interior):
                out.append(_box((b - a, H, e - c), (mx, H / 2, mz)))
    return out


class _Floor:
    """The interior on a ``CELL`` raster of the scene volume, for footprint checks."""

    def __init__(self, interior: tuple[Rect, ...]):
        self.x = -VOLUME_HALF_X + (np.arange(int(round(2 * VOLUME_HALF_X / CELL))) + 0.5) * CELL
        self.z = -VOLUME_HALF_Z + (np.arange(int(round(2 * VOLUME_HALF_Z / CELL))) + 0.5) * CELL
        X, Z = np.meshgrid(self.x, self.z, indexing="ij")
        self.inside = np.zeros(X.shape, dtype=bool)
        for x0, z0, x1, z1 in interior:
            self.inside |= (X > x0) & (X < x1) & (Z > z0) & (Z < z1)

    def cells(self, r: Rect) -> tuple[slice, slice]:
        return (slice(*np.searchsorted(self.x, (r[0], r[2]))), slice(*np.searchsorted(self.z, (r[1], r[3]))))

    def holds(self, r: Rect) -> bool:
        """Is rectangle ``r`` inside the interior (all raster cells it covers)?"""
        if r[0] < -VOLUME_HALF_X or r[1] < -VOLUME_HALF_Z or r[2] > VOLUME_HALF_X or r[3] > VOLUME_HALF_Z:
            return False
        return bool(self.inside[self.cells(r)].all())

    def walkable(self, rects: list[Rect], radius: float, open_radius: float, min_open_m2: float) -> bool:
        """Is the floor left by the footprints one connected walkable region (cells with ``radius``
        clearance; 95% of them in the largest component) with ``min_open_m2`` of ``open_radius`` clearance?"""
        free = self.inside.copy()
        for r in rects:
            free[self.cells(r)] = False
        clear = ndimage.distance_transform_edt(np.pad(free, 1), sampling=CELL)[1:-1, 1:-1]
        ok = clear >= radius
        labels, n = ndimage.label(ok, structure=np.ones((3, 3)))
        if n == 0:
            return False
        biggest = np.bincount(labels.ravel())[1:].max()
        return biggest >= 0.95 * ok.sum() and (clear >= open_radius).sum() * CELL ** 2 >= min_open_m2


def _apart(r: Rect, q: Rect, gap: float) -> bool:
    return r[2] + gap <= q[0] or q[2] + gap <= r[0] or r[3] + gap <= q[1] or q[3] + gap <= r[1]


def _against_wall(rng, floor: _Floor, half: tuple[float, float]) -> tuple[float, float, float, Rect] | None:
    """A spot with the piece's back to a random wall side, facing into the room: (cx, cz, yaw, footprint)."""
    side = int(rng.integers(4))  # the wall behind it: -z, +z, -x, +x
    yaw = (0.0, np.pi, np.pi / 2, -np.pi / 2)[side]
    ex, ez = half if side < 2 else half[::-1]
    cols = np.flatnonzero(floor.inside.any(1)) if side < 2 else np.flatnonzero(floor.inside.any(0))
    along = floor.x if side < 2 else floor.z
    e_along = ex if side < 2 else ez
    lo, hi = along[cols[0]] - CELL / 2 + e_along, along[cols[-1]] + CELL / 2 - e_along
    if hi <= lo:
        return None
    c = rng.uniform(lo, hi)
    band = slice(*np.searchsorted(along, (c - e_along, c + e_along)))
    strip = floor.inside[band] if side < 2 else floor.inside[:, band].T  # (along, across)
    if not strip.any(1).all():
        return None
    across = floor.z if side < 2 else floor.x
    e_across = ez if side < 2 else ex
    if side % 2 == 0:  # back to the low wall: the deepest first inside cell over the band
        w = across[strip.argmax(1).max()] - CELL / 2 + 0.01 + e_across
    else:
        w = across[len(across) - 1 - strip[:, ::-1].argmax(1).max()] + CELL / 2 - 0.01 - e_across
    cx, cz = (c, w) if side < 2 else (w, c)
    return cx, cz, yaw, (cx - ex, cz - ez, cx + ex, cz + ez)


def _free_spot(rng, floor: _Floor, half: tuple[float, float]) -> tuple[float, float, float, Rect]:
    """A spot anywhere in the interior, any of four yaws; ``FREE_GAP`` to the walls is checked by the caller."""
    yaw = float(rng.integers(4)) * np.pi / 2
    ex, ez = half if yaw % np.pi == 0 else half[::-1]
    i, k = np.nonzero(floor.inside)
    j = int(rng.integers(len(i)))
    cx, cz = floor.x[i[j]] + rng.uniform(-CELL, CELL) / 2, floor.z[k[j]] + rng.uniform(-CELL, CELL) / 2
    return float(cx), float(cz), yaw, (cx - ex, cz - ez, cx + ex, cz + ez)


def _furnish(rng, name: str, shape: str, interior: tuple[Rect, ...], kinds: list[tuple[str, bool]]) -> Room | None:
    """The room with every (kind, free-standing) piece placed, or None if one did not fit."""
    floor = _Floor(interior)
    room = Room(name, shape, interior, walls(interior))
    placed: list[tuple[Rect, float]] = []  # footprint, the gap it keeps
    for kind, free in kinds:
        piece = BUILDERS[kind](rng)
        gap = FREE_GAP if free else GAP
        for t in range(PLACE_TRIES):
            spot = _free_spot(rng, floor, piece.half) if free else _against_wall(rng, floor, piece.half)
            if spot is None:
                continue
            cx, cz, yaw, r = spot
            g = [gap] * 4 if free else [0.0] * 4
            if free and t > PLACE_TRIES // 3:
                g[int(rng.integers(4))] = NOOK
            grown = (r[0] - g[0], r[1] - g[1], r[2] + g[2], r[3] + g[3])
            if floor.holds(grown) and all(_apart(r, q, max(gap, g)) for q, g in placed):
                break
        else:
            return None
        M = trimesh.transformations.translation_matrix((cx, 0, cz)) @ trimesh.transformations.rotation_matrix(yaw, [0, 1, 0])
        parts = [p.copy().apply_transform(M) for p in piece.parts]
        lo, hi = trimesh.util.concatenate(parts).bounds
        room.parts += parts
        room.pieces.append(FurniturePiece(kind, round(float(cx), 6), round(float(cz), 6), round(float(yaw), 6),
                                          tuple(round(float(v), 6) for v in (lo[0], lo[2], hi[0], hi[2])),
                                          round(float(hi[1]), 6), free))
        placed.append((r, gap))
    if not floor.walkable([q for q, _ in placed], PLAN_RADIUS, OPEN_CLEARANCE, MIN_OPEN_M2):
        return None
    return room


def make_room(rng: np.random.Generator, name: str, n_furniture: tuple[int, int] | None = None) -> Room:
    """A random room with every requested piece placed: ``n_furniture`` (min, max) pieces, by default
    one per ``M2_PER_PIECE`` of floor; at least half stand free. A room whose pieces do not all fit, or
    whose floor they cut apart, is drawn again (same stream: still seeded); after ``ROOM_DRAWS`` draws
    an :class:`InputError` names the furniture count."""
    for _ in range(ROOM_DRAWS):
        shape, interior = draw_interior(rng)
        area = sum((r[2] - r[0]) * (r[3] - r[1]) for r in interior)
        lo, hi = n_furniture or (max(3, int(area / M2_PER_PIECE[1])), max(3, int(area / M2_PER_PIECE[0])))
        want = int(rng.integers(lo, hi + 1))
        n_free = (want + 1) // 2 + int(rng.random() < 0.3)
        kinds = [(FREE_KINDS[int(rng.integers(len(FREE_KINDS)))], True) if i < n_free else
                 (WALL_KINDS[int(rng.integers(len(WALL_KINDS)))], False) for i in range(want)]
        # wall pieces first (they only fit along the walls), chairs and pillars last (they fit anywhere)
        kinds.sort(key=lambda kf: (kf[0] in ("chair", "pillar"), kf[1]))
        room = _furnish(rng, name, shape, interior, kinds)
        if room is not None:
            return room
    raise InputError("furniture count", f"{name}: {n_furniture or 'the default'} pieces did not fit a walkable room "
                     f"in {ROOM_DRAWS} draws")
