"""A procedural corpus of furnished rooms (superquadric scenes with ground truth) and their scans.

Rooms of six kinds (:data:`ROOM_KINDS`), 6 to 25 objects each, built from parts the way furniture
is (legs, tops, backs, cushions, shelves, handles: one primitive per part), with what makes real
rooms hard for a decomposer: objects touching each other and the walls, objects standing on others
(a lamp on a nightstand, a monitor on a desk, books on shelves), rugs and mats under furniture,
chairs tucked under tables, wall-mounted things (paintings, shelves, a TV), objects turned about
the up axis, thin parts, and one or two walls missing (the open side the cameras look in from).
:func:`room` builds one from a seed (deterministic); :func:`room_scan` samples it as a scanner
would: every outer surface (``"full"``) or only what a few scanner positions see
(``"scanners"``: occlusion holes under and behind furniture), with noise.

The split is fixed here, before anything is tuned: settings may be chosen on
:data:`TUNING_SEEDS` only; :data:`HELD_OUT_SEEDS` are for reporting and are never tuned on. The
kind of a room is ``ROOM_KINDS[seed % 6]`` and its default scan mode alternates every six seeds, so
each split holds every kind with both scan modes.

Units are metres, up is +z, the floor's top face is ``z = 0``.
"""

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from sq2img.rotation import axis_angle_matrix
from sq2img.scene import Primitive, Scene, SceneObject

ROOM_KINDS = ("bedroom", "living_room", "office", "kitchen", "bathroom", "kids_room")
# Fixed before any tuning (issue 23): choose settings on these only...
TUNING_SEEDS = tuple(range(0, 12))
# ...and report on these too; no setting is ever chosen on them.
HELD_OUT_SEEDS = tuple(range(600, 612))
SCAN_MODES = ("full", "scanners")
SHELL_LABELS = ("floor", "wall")
WALL_HEIGHT = 2.5
WALL_THICKNESS = 0.1
BOX = (0.1, 0.1)  # exponents of box-like parts (slightly rounded edges, as furniture)
ROUND = (0.1, 1.0)  # a cylinder (round in plan)
BALL = (1.0, 1.0)
SHELL = (0.03, 0.03)
# Points per square metre of outer surface, and noise, as the project's example scans.
DENSITY = {"floor": 150.0, "wall": 150.0}
FURNITURE_DENSITY = 700.0
NOISE = 0.003
OCCLUDER_DENSITY = 2500.0  # samples per square metre of the z-buffer that decides what a scanner sees


@dataclass(frozen=True)
class ObjectTruth:
    """Ground truth of one object of a room.

    Attributes
    ----------
    id : str
        The scene object's id.
    label : str
        Category (``"bed"``, ``"chair"``, ``"floor"``...).
    parts : tuple of str
        Name of each part, one per primitive of the scene object (same order).
    support : str or None
        Id of the object it stands on or hangs from (``"floor"``, ``"nightstand"``, ``"wall_back"``),
        None for the shell.
    """

    id: str
    label: str
    parts: tuple
    support: str | None

    @property
    def primitive_count(self) -> int:
        """Primitives (parts) of the object."""
        return len(self.parts)


@dataclass(frozen=True)
class Room:
    """A procedural room.

    Attributes
    ----------
    kind : str
        One of :data:`ROOM_KINDS`.
    seed : int
    scene : sq2img.scene.Scene
        The room, cameras ``open_left`` and ``open_right`` looking in from the open side.
    truth : tuple of ObjectTruth
        One per scene object, same order.
    scan_mode : str
        The scan mode this seed is reported with (:data:`SCAN_MODES`).
    scanners : (S, 3) ndarray
        Scanner positions for the ``"scanners"`` mode (inside the room, 1.2-1.6 m high).
    """

    kind: str
    seed: int
    scene: Scene
    truth: tuple
    scan_mode: str
    scanners: np.ndarray

    @property
    def name(self) -> str:
        """``kind_seed``, e.g. ``bedroom_0``."""
        return f"{self.kind}_{self.seed}"


# -- parts ---------------------------------------------------------------------------------------


def _part(centre, half, exponents=BOX):
    """An axis-aligned primitive in an object's local frame (centre (3,), half sizes (3,), metres)."""
    return Primitive.from_arrays(np.maximum(half, 1e-3), exponents, None, centre)


def _box(x, y, z, hx, hy, hz):
    return _part((x, y, z), (hx, hy, hz))


class _Builder:
    """Objects placed in a room: each built in its local frame (z up, footprint centred), then turned
    about z by ``yaw`` degrees and moved to ``at`` (the footprint centre on its support)."""

    def __init__(self):
        self.objects, self.truth, self.counts = [], [], {}

    def add(self, label, parts, at, yaw=0.0, support="floor"):
        """Place ``parts`` (list of (name, Primitive) in the local frame); returns the object's id."""
        k = self.counts.get(label, 0)
        self.counts[label] = k + 1
        ident = label if k == 0 else f"{label}_{k + 1}"
        turn = axis_angle_matrix((0.0, 0.0, 1.0), yaw)
        quaternion = Primitive.from_arrays((1, 1, 1), (1, 1), turn).rotation
        placed = tuple(p.transformed(quaternion, (0.0, 0.0, 0.0), offset=at) for _, p in parts)
        self.objects.append(SceneObject(ident, label, placed))
        self.truth.append(ObjectTruth(ident, label, tuple(name for name, _ in parts), support))
        return ident


def _legs(hx, hy, height, thickness, inset=0.0, round_=False):
    """Four legs (name, Primitive) under a top of half size ``hx`` x ``hy``, ``height`` tall."""
    t = thickness / 2
    exps = ROUND if round_ else BOX
    return [
        (f"leg_{i}", _part((sx * (hx - t - inset), sy * (hy - t - inset), height / 2), (t, t, height / 2), exps))
        for i, (sx, sy) in enumerate(((-1, -1), (1, -1), (-1, 1), (1, 1)))
    ]


def bed(
    rng: np.random.Generator, width: float | None = None, length: float | None = None
) -> tuple[list[tuple[str, Primitive]], tuple[float, float]]:
    """A 5-part bed (frame, mattress, headboard, two pillows); headboard at +y. Local frame."""
    w = width or rng.uniform(1.4, 1.8)
    ln = length or rng.uniform(1.95, 2.1)
    frame_h, mattress_h = rng.uniform(0.25, 0.32), rng.uniform(0.18, 0.24)
    top = frame_h + mattress_h
    parts = [
        ("frame", _box(0, 0, frame_h / 2, w / 2, ln / 2, frame_h / 2)),
        ("mattress", _box(0, -0.02, frame_h + mattress_h / 2, w / 2 - 0.03, ln / 2 - 0.05, mattress_h / 2)),
        ("headboard", _box(0, ln / 2 + 0.03, 0.5, w / 2, 0.03, 0.5)),
    ]
    for i, sx in enumerate((-1, 1)):
        parts.append((f"pillow_{i}", _part((sx * w / 4, ln / 2 - 0.25, top + 0.06), (w / 4 - 0.05, 0.17, 0.06))))
    return parts, (w, ln + 0.06)


def nightstand(rng: np.random.Generator) -> tuple[list[tuple[str, Primitive]], tuple[float, float], float]:
    """A nightstand (body, drawer handle at -y); returns parts, footprint (w, d) and top height."""
    w, d, h = rng.uniform(0.4, 0.5), rng.uniform(0.35, 0.42), rng.uniform(0.5, 0.6)
    parts = [
        ("body", _box(0, 0, h / 2, w / 2, d / 2, h / 2)),
        ("handle", _box(0, -d / 2 - 0.012, h * 0.75, 0.06, 0.012, 0.012)),
    ]
    return parts, (w, d), h


def lamp(rng: np.random.Generator) -> list[tuple[str, Primitive]]:
    """A table lamp: base, stem, shade (3 parts)."""
    base_r, stem_h, shade_h = rng.uniform(0.07, 0.09), rng.uniform(0.2, 0.3), rng.uniform(0.16, 0.2)
    return [
        ("base", _part((0, 0, 0.015), (base_r, base_r, 0.015), ROUND)),
        ("stem", _part((0, 0, 0.03 + stem_h / 2), (0.012, 0.012, stem_h / 2), ROUND)),
        ("shade", _part((0, 0, 0.03 + stem_h + shade_h / 2), (0.13, 0.13, shade_h / 2), ROUND)),
    ]


def wardrobe(rng: np.random.Generator) -> tuple[list[tuple[str, Primitive]], tuple[float, float]]:
    """A wardrobe: body and two door handles at -y (3 parts); footprint (w, d)."""
    w, d, h = rng.uniform(1.0, 1.6), rng.uniform(0.55, 0.62), rng.uniform(1.9, 2.2)
    parts = [("body", _box(0, 0, h / 2, w / 2, d / 2, h / 2))]
    for i, sx in enumerate((-1, 1)):
        parts.append((f"handle_{i}", _box(sx * 0.06, -d / 2 - 0.02, h * 0.5, 0.012, 0.02, 0.15)))
    return parts, (w, d)


def table(
    rng: np.random.Generator, width: float, depth: float, height: float, round_legs: bool = False
) -> list[tuple[str, Primitive]]:
    """A table: top and four legs (5 parts)."""
    top = rng.uniform(0.03, 0.045)
    leg = rng.uniform(0.04, 0.06)
    parts = [("top", _box(0, 0, height - top / 2, width / 2, depth / 2, top / 2))]
    return parts + _legs(width / 2, depth / 2, height - top, leg, 0.03, round_legs)


def chair(
    rng: np.random.Generator, seat_height: float | None = None
) -> tuple[list[tuple[str, Primitive]], tuple[float, float]]:
    """A chair: seat, back (at +y), four legs (6 parts); footprint (w, d)."""
    w, d = rng.uniform(0.42, 0.5), rng.uniform(0.42, 0.5)
    sh = seat_height or rng.uniform(0.44, 0.48)
    seat_t, leg = 0.04, 0.035
    parts = [
        ("seat", _box(0, 0, sh - seat_t / 2, w / 2, d / 2, seat_t / 2)),
        ("back", _box(0, d / 2 - 0.015, sh + 0.22, w / 2, 0.015, 0.22)),
    ]
    return parts + _legs(w / 2, d / 2, sh - seat_t, leg), (w, d)


def office_chair(rng: np.random.Generator) -> tuple[list[tuple[str, Primitive]], tuple[float, float]]:
    """An office chair: base, column, seat, back at +y (4 parts); footprint (w, d)."""
    w = rng.uniform(0.48, 0.56)
    return [
        ("base", _part((0, 0, 0.04), (0.3, 0.3, 0.04), ROUND)),
        ("column", _part((0, 0, 0.25), (0.03, 0.03, 0.17), ROUND)),
        ("seat", _part((0, 0, 0.46), (w / 2, w / 2, 0.04), (0.3, 0.3))),
        ("back", _part((0, w / 2 - 0.02, 0.78), (w / 2 - 0.02, 0.025, 0.26), (0.3, 0.3))),
    ], (0.6, 0.6)


def sofa(rng: np.random.Generator, seats: int | None = None) -> tuple[list[tuple[str, Primitive]], tuple[float, float]]:
    """A sofa: base, back (+y), two arms, ``seats`` seat cushions (5-7 parts); footprint (w, d)."""
    seats = seats or int(rng.integers(2, 4))
    w, d = rng.uniform(0.7, 0.8) * seats + 0.3, rng.uniform(0.85, 0.95)
    base_h, arm = 0.22, 0.15
    parts = [
        ("base", _box(0, 0, base_h / 2, w / 2, d / 2, base_h / 2)),
        ("back", _box(0, d / 2 - 0.1, 0.5, w / 2, 0.1, 0.28)),
    ]
    for i, sx in enumerate((-1, 1)):
        parts.append((f"arm_{i}", _box(sx * (w / 2 - arm / 2), -0.1, 0.33, arm / 2, d / 2 - 0.1, 0.11)))
    inner = w - 2 * arm
    for i in range(seats):
        cx = -inner / 2 + inner * (i + 0.5) / seats
        parts.append(
            (
                f"cushion_{i}",
                _part((cx, -0.1, base_h + 0.07), (inner / seats / 2 - 0.01, d / 2 - 0.12, 0.07), (0.3, 0.3)),
            )
        )
    return parts, (w, d)


def armchair(rng: np.random.Generator) -> tuple[list[tuple[str, Primitive]], tuple[float, float]]:
    """An armchair: base, back, two arms, cushion (5 parts); footprint (w, d)."""
    parts, (w, d) = sofa(rng, seats=1)
    return parts, (w, d)


def bookshelf(
    rng: np.random.Generator, shelves: int | None = None
) -> tuple[list[tuple[str, Primitive]], tuple[float, float], list[float], float]:
    """A bookshelf open at -y: two sides, ``shelves`` boards and a back (5-8 parts); footprint, board heights."""
    shelves = shelves or int(rng.integers(3, 6))
    w, d, h = rng.uniform(0.7, 1.0), rng.uniform(0.28, 0.35), rng.uniform(1.5, 2.0)
    t = 0.02
    parts = [(f"side_{i}", _box(sx * (w / 2 - t / 2), 0, h / 2, t / 2, d / 2, h / 2)) for i, sx in enumerate((-1, 1))]
    parts.append(("back", _box(0, d / 2 - 0.005, h / 2, w / 2 - t, 0.005, h / 2)))
    heights = [0.05 + (h - 0.1) * k / (shelves - 1) for k in range(shelves)]
    for k, z in enumerate(heights):
        parts.append((f"shelf_{k}", _box(0, -0.005, z, w / 2 - t, d / 2 - 0.01, t / 2)))
    return parts, (w, d), [z + t / 2 for z in heights], w - 2 * t


def books(rng: np.random.Generator, width: float, depth: float) -> list[tuple[str, Primitive]]:
    """A row of 3-6 upright books filling part of a shelf ``width`` wide (one part each)."""
    count = int(rng.integers(3, 7))
    x, parts = -width / 2 + 0.02, []
    for k in range(count):
        t, h = rng.uniform(0.025, 0.05), rng.uniform(0.18, 0.26)
        parts.append((f"book_{k}", _box(x + t / 2, 0, h / 2, t / 2, depth / 2 - 0.03, h / 2)))
        x += t
    return parts


def monitor(rng: np.random.Generator) -> list[tuple[str, Primitive]]:
    """A monitor: stand base, neck, screen (3 parts)."""
    w, h = rng.uniform(0.5, 0.65), rng.uniform(0.3, 0.38)
    return [
        ("stand", _box(0, 0.02, 0.008, 0.1, 0.08, 0.008)),
        ("neck", _box(0, 0.05, 0.12, 0.02, 0.015, 0.11)),
        ("screen", _box(0, 0.02, 0.14 + h / 2, w / 2, 0.015, h / 2)),
    ]


def plant(rng: np.random.Generator, small: bool = False) -> list[tuple[str, Primitive]]:
    """A pot plant: pot and foliage (2 parts)."""
    r, h = (rng.uniform(0.05, 0.06), 0.1) if small else (rng.uniform(0.1, 0.16), rng.uniform(0.2, 0.3))
    return [
        ("pot", _part((0, 0, h / 2), (r, r, h / 2), ROUND)),
        ("foliage", _part((0, 0, h + r * 1.6), (r * 1.8, r * 1.8, r * 2.0), BALL)),
    ]


def rug(rng: np.random.Generator, width: float, depth: float, label: str = "rug") -> list[tuple[str, Primitive]]:
    """A rug or mat: one 1 cm slab."""
    return [(label, _box(0, 0, 0.005, width / 2, depth / 2, 0.005))]


def cabinet(
    rng: np.random.Generator, width: float, depth: float, height: float, handles: int = 1, top: bool = True
) -> list[tuple[str, Primitive]]:
    """A cabinet: body, optional worktop, ``handles`` handles at -y (2-4 parts)."""
    parts = [("body", _box(0, 0, (height - 0.04 * top) / 2, width / 2, depth / 2, (height - 0.04 * top) / 2))]
    if top:
        parts.append(("worktop", _box(0, -0.01, height - 0.02, width / 2, depth / 2 + 0.01, 0.02)))
    for k in range(handles):
        x = -width / 2 + width * (k + 0.5) / handles
        parts.append((f"handle_{k}", _box(x, -depth / 2 - 0.015, height * 0.8, 0.08, 0.015, 0.012)))
    return parts


def wall_thing(kind: str, rng: np.random.Generator) -> tuple[list[tuple[str, Primitive]], float]:
    """Something hung on a wall, its back at local y = 0 facing -y: (parts, width, height)."""
    if kind == "painting":
        w, h = rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.7)
        return [("canvas", _box(0, -0.015, 0, w / 2, 0.015, h / 2))], w
    if kind == "tv":
        w = rng.uniform(1.0, 1.3)
        return [("screen", _box(0, -0.03, 0, w / 2, 0.03, w * 0.29))], w
    if kind == "mirror":
        w = rng.uniform(0.5, 0.7)
        return [("glass", _box(0, -0.01, 0, w / 2, 0.01, w * 0.6))], w
    w = rng.uniform(0.6, 1.0)  # a wall shelf: board and bracket
    return [
        ("board", _box(0, -0.11, 0, w / 2, 0.11, 0.012)),
        ("bracket", _box(0, -0.01, -0.08, w / 2 - 0.05, 0.01, 0.07)),
    ], w


# -- the room ------------------------------------------------------------------------------------


class _Layout:
    """The room's walls (inner faces at x = +-hx, y = +-hy) and the placement helpers of its furniture."""

    def __init__(self, rng, builder):
        self.rng, self.b = rng, builder
        self.hx, self.hy = rng.uniform(1.7, 2.4), rng.uniform(1.6, 2.2)

    def against(self, wall, depth, along=0.0, gap=0.0):
        """(at, yaw) of an object of local depth ``depth`` with its back (+y) against ``wall``."""
        hx, hy = self.hx, self.hy
        off = depth / 2 + gap
        return {
            "back": ((along, hy - off, 0.0), 0.0),
            "front": ((along, -hy + off, 0.0), 180.0),
            "left": ((-hx + off, along, 0.0), 90.0),
            "right": ((hx - off, along, 0.0), -90.0),
        }[wall]

    def hang(self, kind, wall, along, height):
        """Hang a wall thing (:func:`wall_thing`) on ``wall`` at ``height`` (centre)."""
        parts, _ = wall_thing(kind, self.rng)
        (x, y, _), yaw = self.against(wall, 0.0, along)
        return self.b.add(kind, parts, (x, y, height), yaw + 0.0, support=f"wall_{wall}")

    def on(self, label, parts, support, at, height, yaw=0.0):
        """Place ``parts`` on top of ``support`` (its top at ``height``) at world (x, y) ``at``."""
        return self.b.add(label, parts, (at[0], at[1], height), yaw, support)


def _world(at, yaw, local):
    """World (x, y) of a local (x, y) of an object placed at ``at`` turned by ``yaw`` degrees."""
    c, s = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
    return (at[0] + c * local[0] - s * local[1], at[1] + s * local[0] + c * local[1])


def _bedroom(r, lay, kids=False):
    b = lay.b
    parts, (w, d) = bed(r, width=r.uniform(0.9, 1.0) if kids else None, length=1.9 if kids else None)
    bed_x = r.uniform(-0.3, 0.3) * (lay.hx - w)
    at, yaw = lay.against("back", d, bed_x)
    b.add("rug", rug(r, w + 0.8, 1.4), (bed_x, lay.hy - d * 0.6, 0.0))
    b.add("bed", parts, (at[0], at[1], 0.01), yaw, support="rug")
    for side in (-1, 1) if not kids else (1,):
        ns, (nw, nd), nh = nightstand(r)
        nat, nyaw = lay.against("back", nd, bed_x + side * (w / 2 + nw / 2))  # touching the bed
        b.add("nightstand", ns, nat, nyaw)
        if side == 1:
            lay.on("lamp", lamp(r), "nightstand", nat[:2], nh)
    wparts, (ww, wd) = wardrobe(r)
    wall = "left" if r.random() < 0.5 else "right"
    b.add("wardrobe", wparts, *lay.against(wall, wd, r.uniform(-0.5, 0.2) * lay.hy))
    lay.hang("painting", "back", bed_x, 1.55)
    if kids:
        b.add("ball", [("ball", _part((0, 0, 0.12), (0.12, 0.12, 0.12), BALL))], (r.uniform(-0.5, 0.5), -0.3, 0.0))
        box_parts = cabinet(r, 0.6, 0.4, 0.45, handles=2, top=False)
        other = "right" if wall == "left" else "left"
        at, yaw = lay.against(other, 0.4, -0.3 * lay.hy)
        b.add("toy_box", box_parts, at, yaw)
        b.add("ball", [("ball", _part((0, 0, 0.1), (0.1, 0.1, 0.1), BALL))], (at[0], at[1], 0.45), support="toy_box")
        shelf, (sw, sd), tops, inner = bookshelf(r, shelves=3)
        sat, syaw = lay.against(other, sd, 0.45 * lay.hy)
        b.add("bookshelf", shelf, sat, syaw)
        lay.on("books", books(r, inner, sd), "bookshelf", sat[:2], tops[1], syaw)
        table_parts = table(r, 0.7, 0.5, 0.5, round_legs=True)
        tat = (r.uniform(-0.3, 0.3), -lay.hy + 0.9)
        b.add("table", table_parts, (*tat, 0.0), r.uniform(-20, 20))
        stool = [("seat", _part((0, 0, 0.3), (0.16, 0.16, 0.02), ROUND))] + _legs(0.1, 0.1, 0.28, 0.03, round_=True)
        b.add("stool", stool, (tat[0] + 0.55, tat[1], 0.0))
        b.add("mat", rug(r, 1.2, 0.8, "mat"), (tat[0], tat[1] + 0.0, 0.0), support="floor")
        lay.hang("shelf", "back", -lay.hx + 0.6, 1.4)
    else:
        desk = table(r, 1.0, 0.55, 0.74)
        other = "right" if wall == "left" else "left"
        dat, dyaw = lay.against(other, 0.55, -0.45 * lay.hy)
        b.add("desk", desk, dat, dyaw)
        cparts, (cw, cd) = chair(r)
        # tucked under the desk: its seat front under the desk's edge, facing the desk
        cat = _world(dat, dyaw, (0.0, -0.55 / 2 - cd / 2 + 0.12))
        b.add("chair", cparts, (*cat, 0.0), dyaw + 180.0)


def _living_room(r, lay):
    b = lay.b
    parts, (w, d) = sofa(r, seats=3 if lay.hx > 2.1 else 2)
    at, yaw = lay.against("back", d, r.uniform(-0.15, 0.15))
    b.add("rug", rug(r, w + 0.4, 1.6), (at[0], lay.hy - d - 0.8, 0.0))
    b.add("sofa", parts, at, yaw)
    ct = table(r, 1.0, 0.55, 0.42) + [("shelf", _box(0, 0, 0.1, 0.44, 0.22, 0.012))]
    b.add("coffee_table", ct, (at[0], lay.hy - d - 0.7, 0.01))
    apart, (aw, ad) = armchair(r)
    side = 1 if r.random() < 0.5 else -1
    ax = side * min(abs(at[0] + side * (w / 2 + 0.9)), lay.hx - 0.75)
    b.add("armchair", apart, (ax, lay.hy - d - 0.8, 0.0), side * 90.0 + r.uniform(-30, 30) + 180)
    stand = cabinet(r, 1.4, 0.42, 0.5, handles=2)
    sat, syaw = lay.against("front", 0.42, at[0])
    b.add("tv_stand", stand, sat, syaw)
    lay.hang("tv", "front", at[0], 1.15)
    shelf, (sw, sd), tops, inner = bookshelf(r)
    wall = "left" if side > 0 else "right"
    bat, byaw = lay.against(wall, sd, r.uniform(-0.3, 0.3) * lay.hy)
    b.add("bookshelf", shelf, bat, byaw)
    for k in (0, 2):
        lay.on("books", books(r, inner, sd), "bookshelf", _world(bat, byaw, (0, 0.0)), tops[k], byaw)
    b.add("plant", plant(r), (-lay.hx * side + 0.3 * side, lay.hy - 0.3, 0.0))
    lay.hang("painting", "back", at[0], 1.6)


def _office(r, lay):
    b = lay.b
    wall = "left" if r.random() < 0.5 else "right"
    away = 1.0 if wall == "left" else -1.0  # the filing cabinet's side: away from the bookshelves
    dx = away * r.uniform(-lay.hx + 1.15, lay.hx - 1.2)
    dat, dyaw = lay.against("back", 0.7, dx)
    b.add("desk", table(r, 1.4, 0.7, 0.74), dat, dyaw)
    lay.on("monitor", monitor(r), "desk", _world(dat, dyaw, (0, 0.15)), 0.74, dyaw)
    lay.on(
        "keyboard", [("keys", _box(0, 0, 0.012, 0.22, 0.07, 0.012))], "desk", _world(dat, dyaw, (0, -0.15)), 0.74, dyaw
    )
    cparts, _ = office_chair(r)
    b.add("office_chair", cparts, (*_world(dat, dyaw, (0.1, -0.75)), 0.0), dyaw + 180 + r.uniform(-25, 25))
    b.add("mat", rug(r, 1.2, 1.2, "mat"), (*_world(dat, dyaw, (0.1, -0.75)), 0.0))
    fc = cabinet(r, 0.45, 0.6, 0.7, handles=2, top=False)
    fat = _world(dat, dyaw, (away * 0.925, 0.05))  # touching the desk's side
    b.add("filing_cabinet", fc, (*fat, 0.0), dyaw)
    lay.on(
        "printer",
        [("body", _box(0, 0, 0.1, 0.21, 0.19, 0.1)), ("tray", _box(0, -0.22, 0.05, 0.15, 0.04, 0.01))],
        "filing_cabinet",
        fat,
        0.7,
        dyaw,
    )
    for k, along in enumerate((-0.5, 0.45)):
        shelf, (sw, sd), tops, inner = bookshelf(r)
        bat, byaw = lay.against(wall, sd, along * lay.hy + k * 0.0)
        b.add("bookshelf", shelf, bat, byaw)
        lay.on("books", books(r, inner, sd), "bookshelf", bat[:2], tops[1 + k], byaw)
    b.add("plant", plant(r), (-0.8 * lay.hx if wall == "right" else 0.8 * lay.hx, -0.4, 0.0))
    lay.hang("shelf", "back", dat[0] + 0.2, 1.5)
    lay.hang("painting", "left" if wall == "right" else "right", 0.2, 1.5)


def _kitchen(r, lay):
    b = lay.b
    run = min(2 * lay.hx - 0.8, 2.8)
    units = int(r.integers(2, 4))
    for k in range(units):
        along = -run / 2 + run * (k + 0.5) / units
        b.add("cabinet", cabinet(r, run / units, 0.6, 0.9, handles=2), *lay.against("back", 0.6, along))
    fat, fyaw = lay.against("back", 0.68, run / 2 + 0.36)
    if fat[0] + 0.35 < lay.hx:
        b.add(
            "fridge",
            [("body", _box(0, 0, 0.9, 0.33, 0.34, 0.9)), ("handle", _box(-0.25, -0.36, 1.1, 0.012, 0.02, 0.3))],
            fat,
            fyaw,
        )
    lay.on(
        "kettle",
        [("body", _part((0, 0, 0.1), (0.08, 0.08, 0.1), ROUND)), ("handle", _box(0.09, 0, 0.13, 0.015, 0.02, 0.06))],
        "cabinet",
        (-run / 2 + 0.3, lay.hy - 0.3),
        0.9,
    )
    tw, td = r.uniform(1.3, 1.6), r.uniform(0.8, 0.9)
    centre, yaw = (r.uniform(-0.3, 0.3), -0.2), r.uniform(-15, 15)
    b.add("table", table(r, tw, td, 0.75), (*centre, 0.0), yaw)
    for k, (sx, ly, turn) in enumerate(((-1, -td / 2, 180), (1, -td / 2, 180), (-1, td / 2, 0), (1, td / 2, 0))):
        cparts, (cw, cd) = chair(r)
        lx = sx * (tw / 2 - 0.18 - cw / 2)  # clear of the table's legs
        tucked = 0.12 if k % 2 == 0 else -0.2  # some under the table, some pulled out
        ly2 = ly + (-1 if ly < 0 else 1) * (cd / 2 - tucked)
        b.add("chair", cparts, (*_world(centre, yaw, (lx, ly2)), 0.0), yaw + turn)
    lay.hang("shelf", "back", -run / 4, 1.6)
    lay.on("plant", plant(r, small=True), "shelf", (-run / 4, lay.hy - 0.11), 1.612)
    b.add("mat", rug(r, 1.0, 0.6, "mat"), (0.0, lay.hy - 0.95, 0.0))


def _bathroom(r, lay):
    b = lay.b
    tub = [("tub", _part((0, 0, 0.28), (0.8, 0.36, 0.28), (0.2, 0.2))), ("rim", _box(0, 0, 0.57, 0.82, 0.38, 0.02))]
    wall = "left" if r.random() < 0.5 else "right"
    b.add("bathtub", tub, *lay.against(wall, 0.76, lay.hy - 0.85))
    b.add("mat", rug(r, 0.8, 0.5, "mat"), (0.0, 0.0, 0.0))
    toilet = [
        ("base", _part((0, -0.05, 0.2), (0.17, 0.22, 0.2), (0.3, 0.6))),
        ("seat", _part((0, -0.08, 0.42), (0.19, 0.25, 0.03), (0.3, 0.8))),
        ("tank", _box(0, 0.22, 0.6, 0.2, 0.09, 0.2)),
    ]
    tat, tyaw = lay.against("back", 0.62, r.uniform(-0.3, 0.2))
    b.add("toilet", toilet, tat, tyaw)
    sink = cabinet(r, 0.8, 0.5, 0.85, handles=2) + [("basin", _part((0, -0.02, 0.9), (0.25, 0.17, 0.06), (0.3, 1.0)))]
    other = "right" if wall == "left" else "left"
    sat, syaw = lay.against(other, 0.5, -0.2 * lay.hy)
    b.add("sink", sink, sat, syaw)
    lay.hang("mirror", other, -0.2 * lay.hy, 1.5)
    lay.hang("shelf", "back", tat[0] + 0.7, 1.3)
    b.add(
        "laundry_basket",
        [("basket", _part((0, 0, 0.28), (0.2, 0.2, 0.28), ROUND))],
        (*_world(sat, syaw, (0.7, 0.05)), 0.0),
    )


_KIND_BUILDERS = {
    "bedroom": _bedroom,
    "living_room": _living_room,
    "office": _office,
    "kitchen": _kitchen,
    "bathroom": _bathroom,
    "kids_room": lambda r, lay: _bedroom(r, lay, kids=True),
}


def _shell(builder, lay, missing):
    """The floor (top at z = 0) and the walls not in ``missing``."""
    t, h = WALL_THICKNESS, WALL_HEIGHT
    hx, hy = lay.hx, lay.hy
    floor = Primitive.from_arrays((hx + t, hy + t, 0.05), SHELL, None, (0.0, 0.0, -0.05))
    builder.objects.insert(0, SceneObject("floor", "floor", (floor,)))
    builder.truth.insert(0, ObjectTruth("floor", "floor", ("floor",), None))
    walls = {
        "back": ((0.0, hy + t / 2, h / 2), (hx + t, t / 2, h / 2)),
        "front": ((0.0, -hy - t / 2, h / 2), (hx + t, t / 2, h / 2)),
        "left": ((-hx - t / 2, 0.0, h / 2), (t / 2, hy + t, h / 2)),
        "right": ((hx + t / 2, 0.0, h / 2), (t / 2, hy + t, h / 2)),
    }
    k = 1
    for name, (centre, half) in walls.items():
        if name in missing:
            continue
        prim = Primitive.from_arrays(half, SHELL, None, centre)
        builder.objects.insert(k, SceneObject(f"wall_{name}", "wall", (prim,)))
        builder.truth.insert(k, ObjectTruth(f"wall_{name}", "wall", ("wall",), None))
        k += 1


def in_objects(point: Sequence[float], objects: Sequence[SceneObject], margin: float = 0.15) -> bool:
    """Whether ``point`` (3,) lies within ``margin`` (metres) of the box of a primitive of ``objects``."""
    for obj in objects:
        for prim in obj.primitives:
            local = (np.asarray(point) - np.asarray(prim.translation)) @ prim.rotation_matrix
            if (np.abs(local) < np.asarray(prim.scale) + margin).all():
                return True
    return False


def _cameras(lay, missing, objects, scene_up="z"):
    """Two cameras in the open side's corners, at eye height, looking across the room; an eye
    within half a metre of furniture there (a wardrobe in the corner) steps back across the open side."""
    from sq2img.camera import Camera

    hx, hy = lay.hx, lay.hy
    inside = 0.35
    eyes = [(-hx + inside, -hy + inside, 1.6), (hx - inside, -hy + inside, 1.6)]
    back = np.array([0.0, -0.1, 0.0])
    if "front" not in missing and "left" in missing:  # look in from the left instead
        eyes = [(-hx + inside, -hy + inside, 1.6), (-hx + inside, hy - inside, 1.6)]
        back = np.array([-0.1, 0.0, 0.0])
    furniture = [o for o in objects if o.label not in SHELL_LABELS]
    for k, eye in enumerate(eyes):
        while in_objects(eye, furniture, margin=0.5):  # half a metre clear: no face fills the view
            eye = tuple(float(v) for v in np.asarray(eye) + back)
        eyes[k] = eye
    targets = [(0.35 * hx, 0.35 * hy, 0.5), (-0.35 * hx, 0.35 * hy, 0.5)]
    if eyes[1][1] > 0:
        targets = [(0.4 * hx, 0.2 * hy, 0.5), (0.4 * hx, -0.2 * hy, 0.5)]
    return {
        name: Camera(eye, target, 70.0, 256, 256)
        for name, eye, target in zip(("open_left", "open_right"), eyes, targets, strict=True)
    }


def room(seed: int, kind: str | None = None) -> Room:
    """The room of ``seed`` (deterministic): kind ``ROOM_KINDS[seed % 6]`` unless ``kind`` is given.

    Parameters
    ----------
    seed : int
    kind : str, optional
        One of :data:`ROOM_KINDS`.

    Returns
    -------
    Room
    """
    from sq2img.errors import Sq2imgError

    kind = kind or ROOM_KINDS[seed % len(ROOM_KINDS)]
    if kind not in _KIND_BUILDERS:
        raise Sq2imgError(f"room: kind={kind!r}: use one of {', '.join(ROOM_KINDS)}")
    rng = np.random.default_rng([seed, ROOM_KINDS.index(kind)])
    builder = _Builder()
    lay = _Layout(rng, builder)
    _KIND_BUILDERS[kind](rng, lay)
    # One or two walls missing: always the front (the cameras' side), sometimes one side too,
    # never one that something hangs on.
    hung = {t.support[5:] for t in builder.truth if t.support and t.support.startswith("wall_")}
    missing = ["front"] if "front" not in hung else ["left" if "left" not in hung else "right"]
    side = [w for w in ("left", "right") if w not in hung and w not in missing]
    if side and rng.random() < 0.5:
        missing.append(side[int(rng.integers(len(side)))])
    _shell(builder, lay, set(missing))
    scene = Scene(objects=tuple(builder.objects), cameras=_cameras(lay, set(missing), builder.objects), up="z")
    mode = SCAN_MODES[(seed // len(ROOM_KINDS)) % 2]
    scanners = np.array(
        [[r * lay.hx, s * lay.hy, h] for r, s, h in ((-0.55, -0.6, 1.5), (0.6, -0.45, 1.3), (0.1, 0.05, 1.6))]
    )
    return Room(kind, seed, scene, tuple(builder.truth), mode, scanners)


def rooms(seeds: Iterable[int]) -> list[Room]:
    """:func:`room` of every seed in ``seeds`` (e.g. :data:`TUNING_SEEDS`)."""
    return [room(int(s)) for s in seeds]


# -- scans ---------------------------------------------------------------------------------------


def _surface_samples(scene, rng, oversample=3, density=None):
    """Area-uniform samples of every primitive: points (M, 3), object index (M,), primitive index (M,).

    ``oversample`` times the scan's density per label, or ``density`` per square metre everywhere.
    """
    import trimesh

    points, owners, prims = [], [], []
    p = 0
    for k, obj in enumerate(scene.objects):
        for prim in obj.primitives:
            mesh = prim.mesh(24)
            per_area = density or oversample * DENSITY.get(obj.label, FURNITURE_DENSITY)
            count = max(40, int(per_area * mesh.area))
            samples, _ = trimesh.sample.sample_surface(mesh, count, seed=int(rng.integers(2**31)))
            points.append(np.asarray(samples))
            owners.append(np.full(len(samples), k))
            prims.append(np.full(len(samples), p))
            p += 1
    return np.concatenate(points), np.concatenate(owners), np.concatenate(prims)


def _buried(points, prims, scene, margin=1.05, slack=1e-3):
    """(M,) bool: the sample lies inside or on another primitive (of any object): hidden in the union,
    or on a face that touches another (a rug under a bed, a book against a shelf's side)."""
    from sq2img import superquadric

    buried = np.zeros(len(points), bool)
    flat = [prim for obj in scene.objects for prim in obj.primitives]
    for j, prim in enumerate(flat):
        lo, hi = prim.bounds()
        lo, hi = lo - slack, hi + slack  # a face on another's lies on its bounds, up to rounding
        near = np.flatnonzero((prims != j) & (points >= lo).all(1) & (points <= hi).all(1))
        if len(near) == 0:
            continue
        local = (points[near] - np.asarray(prim.translation)) @ prim.rotation_matrix
        # ``slack`` on the semi-axes too: F of a box-like primitive (exponents 0.03) grows so fast
        # that a touching face's samples, a tenth of a millimetre off after meshing, pass ``margin``.
        inside = superquadric.inside_outside(local, np.asarray(prim.scale) + slack, prim.exponents) < margin
        buried[near[inside]] = True
    return buried


def _visible(points, scanners, occluders, degrees=0.75, slack=0.03):
    """(M,) bool: ``points`` seen from at least one scanner (a spherical z-buffer of the dense
    ``occluders`` samples, ``degrees`` wide cells; within ``slack`` metres and 1 % of the nearest)."""
    seen = np.zeros(len(points), bool)
    for eye in scanners:
        cell, dist = _cells(points, eye, degrees)
        cover, depth = _cells(occluders, eye, degrees)
        order = np.argsort(cover)
        unique, start = np.unique(cover[order], return_index=True)
        nearest = np.minimum.reduceat(depth[order], start)
        slot = np.clip(np.searchsorted(unique, cell), 0, len(unique) - 1)
        first = np.where(unique[slot] == cell, nearest[slot], np.inf)
        seen |= dist <= first * 1.01 + slack
    return seen


def _cells(points, eye, degrees):
    """Spherical cell id (M,) of every point seen from ``eye`` and its distance (M,)."""
    ray = points - eye
    dist = np.linalg.norm(ray, axis=1)
    azimuth = np.degrees(np.arctan2(ray[:, 1], ray[:, 0]))
    elevation = np.degrees(np.arcsin(np.clip(ray[:, 2] / np.maximum(dist, 1e-9), -1, 1)))
    # Cells of about equal solid angle: the azimuth step grows with 1 / cos(elevation).
    row = np.floor((elevation + 90.0) / degrees).astype(int)
    step = degrees / np.maximum(np.cos(np.radians(row * degrees - 90.0 + degrees / 2)), 0.05)
    col = np.floor((azimuth + 180.0) / step).astype(int)
    return row * 100000 + col, dist


def room_scan(
    room_: Room, mode: str | None = None, noise: float = NOISE, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A scan of a room: its outer surfaces sampled with noise, and the ground truth of every point.

    Parameters
    ----------
    room_ : Room
    mode : {"full", "scanners"}, optional
        ``"full"``: every outer surface (floor and walls from inside only, as
        ``examples/point_clouds/make_point_clouds.py`` samples); ``"scanners"``: only what one of the
        room's three scanner positions sees (holes under and behind furniture). Default the room's
        ``scan_mode``.
    noise : float
        Gaussian noise (metres).
    seed : int

    Returns
    -------
    points : (N, 3) float64 ndarray
    instance : (N,) int ndarray
        Index of each point's object in ``room_.scene.objects`` (and ``room_.truth``).
    part : (N,) int ndarray
        Index of each point's primitive within its object.
    """
    from sq2img.errors import Sq2imgError

    mode = mode or room_.scan_mode
    if mode not in SCAN_MODES:
        raise Sq2imgError(f"room_scan: mode={mode!r}: use one of {', '.join(SCAN_MODES)}")
    scene = room_.scene
    rng = np.random.default_rng([room_.seed, seed])
    points, owners, prims = _surface_samples(scene, rng)
    keep = ~_buried(points, prims, scene)
    if mode == "scanners":
        # The occluders: every surface, evenly and densely (a sparse wall would let what is behind show).
        keep &= _visible(points, room_.scanners, _surface_samples(scene, rng, density=OCCLUDER_DENSITY)[0])
    else:
        keep &= _faces_room(points, owners, prims, scene, room_)
    points, owners, prims = points[keep], owners[keep], prims[keep]
    # Down to the target density (the oversampling left room for the buried and hidden samples).
    pick = rng.random(len(points)) < 1.0 / 3.0
    points, owners, prims = points[pick], owners[pick], prims[pick]
    first = np.cumsum([0] + [len(o.primitives) for o in scene.objects])[:-1]
    return points + rng.normal(scale=noise, size=points.shape), owners, prims - first[owners]


def _faces_room(points, owners, prims, scene, room_, gap=0.03):
    """(M,) bool: furniture samples but the undersides less than ``gap`` (metres) above the floor
    (no scanner sees under a bed frame standing on a rug), and floor and wall samples on the face
    towards the room."""
    keep = np.ones(len(points), bool)
    flat = [prim for obj in scene.objects if obj.label not in SHELL_LABELS for prim in obj.primitives]
    first = sum(len(obj.primitives) for obj in scene.objects if obj.label in SHELL_LABELS)
    for j, prim in enumerate(flat, start=first):
        bottom = prim.bounds()[0][2]
        if bottom < gap:
            keep[(prims == j) & (points[:, 2] < bottom + 2e-3)] = False
    for k, obj in enumerate(scene.objects):
        if obj.label not in SHELL_LABELS:
            continue
        mine = owners == k
        prim = obj.primitives[0]
        local = (points[mine] - np.asarray(prim.translation)) @ prim.rotation_matrix
        thin = int(np.argmin(prim.scale))
        # The face towards the room's centre (z = 1 m, the middle of the walls' height).
        centre = (np.array([0.0, 0.0, 1.0]) - np.asarray(prim.translation)) @ prim.rotation_matrix
        face = np.sign(centre[thin]) * local[:, thin] > 0.5 * prim.scale[thin]
        keep[np.flatnonzero(mine)[~face]] = False
    return keep


def scan_ply_bytes(points: np.ndarray, instance: np.ndarray | None = None, names: Sequence[str] | None = None) -> bytes:
    """Binary PLY of ``points`` (N, 3) with an optional int ``instance`` property and string ``label``
    property (``names``, one per point), as the project's example scans are written."""
    fields: list[tuple] = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if instance is not None:
        fields.append(("instance", "<i4"))
    width = max((len(n) for n in names), default=0) if names is not None else 0
    if names is not None:
        fields += [("count", "u1"), ("label", "u1", (width,))]
    table = np.zeros(len(points), dtype=fields)
    table["x"], table["y"], table["z"] = np.asarray(points).T
    if instance is not None:
        table["instance"] = instance
    if names is not None:
        table["count"] = width
        table["label"] = np.frombuffer("".join(n.ljust(width) for n in names).encode(), np.uint8).reshape(-1, width)
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(points)}"]
    kinds = {"<f4": "float", "<i4": "int"}
    header += [f"property {kinds[f[1]]} {f[0]}" for f in fields if f[0] not in ("count", "label")]
    header += ["property list uchar uchar label"] if names is not None else []
    return ("\n".join(header + ["end_header"]) + "\n").encode() + table.tobytes()
