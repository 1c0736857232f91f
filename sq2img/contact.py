"""Contact between scene objects: how deep they interpenetrate, how far they float, where they come to rest.

An object is the union of its superquadrics. Every measure here starts from surface samples of the
primitives (a lattice over each primitive's local bounding box, about :attr:`ContactOptions.spacing`
apart and at most 33 per axis, pushed radially onto the surface, so box corners, edges and poles are
always samples) and the exact inside-outside function of the others, through its gauge
``G = F^(e1/2)`` (:func:`sq2img.superquadric.gauge_gradient`), solved by Newton's method to a
fraction of :attr:`ContactOptions.precision`:

- **Penetration depth** of two objects: the deepest point of either's surface inside the other. The
  depth of a point inside a primitive is its distance to that primitive's surface: the shortest exit
  along the local axes, the radial direction and the normal, then along the normal of the exit point
  (foot-point iterations). The deepest samples are refined by a local search on the surface.
- **Contact distance** along a direction: how far objects can move before they touch others, from rays
  of their samples facing the direction and of the others' samples facing back; the closest is
  refined the same way. A primitive a ray starts inside of (or touching) is ignored, so objects
  slide along what they touch (a chair on the floor moved sideways) without stopping at once.
- **Gap below** an object: its contact distance down the scene's up axis, to another object or,
  where nothing is below it, to the floor: the plane at the top of an object labelled ``floor``.

Every length passed in or returned is in scene units, except :class:`ContactOptions`, which states
tolerances in metres. Exponents above 2 make primitives non-convex; their rays and depths are
approximations. Overlaps narrower than the sample spacing in every direction can be missed.
"""

import dataclasses
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import superquadric
from .errors import Sq2imgError
from .rotation import quaternion_to_matrix
from .scene import Scene, SceneObject

SHELL_LABELS = frozenset({"floor", "wall", "ceiling"})
"""Labels of the room shell: never floating, and pairs of shell objects (walls meeting) never interpenetrate."""

WALL_LABELS = frozenset(
    {
        "painting",
        "picture",
        "picture_frame",
        "frame",
        "poster",
        "photo",
        "artwork",
        "mirror",
        "clock",
        "wall_clock",
        "tv",
        "television",
        "wall_shelf",
        "floating_shelf",
        "curtain",
        "curtains",
        "blinds",
        "window",
        "radiator",
        "wall_lamp",
        "sconce",
        "wall_cabinet",
        "whiteboard",
        "air_conditioner",
        "towel_rail",
        "coat_hook",
    }
)
"""Labels of things hung on walls, exempt from the floating check unless their ``mount`` is ``floor``."""

CEILING_LABELS = frozenset(
    {"ceiling_lamp", "ceiling_light", "pendant_lamp", "pendant_light", "chandelier", "ceiling_fan", "smoke_detector"}
)
"""Labels of things hung from the ceiling, exempt from the floating check unless their ``mount`` is ``floor``."""

FACING = 0.1
"""A sample faces a direction when its normal's component along it exceeds this (about 84 degrees)."""
MAX_CELLS = 32
"""Most lattice cells along one axis of a primitive (so at most 33 samples across it)."""
_NEWTON_STEPS = 60
_SEARCH_STEPS = 40
_REFINED = 4  # candidates refined per measured pair


def normalised_label(label: str) -> str:
    """A label as the label lists hold it: lower case, spaces and hyphens as ``_`` (``Wall Clock``: ``wall_clock``)."""
    return "_".join(label.strip().lower().replace("-", " ").split())


@dataclass(frozen=True)
class ContactOptions:
    """How contact is measured and what the checks tolerate (lengths in metres, whatever the scene's units).

    Attributes
    ----------
    contact_tolerance : float
        Interpenetration up to this depth is contact, not a problem (a rug under a bed, books on a
        shelf). Default 1 cm.
    float_tolerance : float
        A gap below an object up to this is resting, not floating. Default 1 cm.
    precision : float
        Depths, gaps and resting positions are found to within this. Default 1 mm.
    spacing : float
        Target distance between surface samples (large primitives get at most 33 per axis).
        Default 5 cm.
    wall_labels, ceiling_labels : frozenset of str
        Labels exempt from the floating check (:data:`WALL_LABELS`, :data:`CEILING_LABELS`).
    strict : bool
        Whether callers that check (``sq2img validate --physical``, edit scripts) treat problems as errors.
    """

    contact_tolerance: float = 0.01
    float_tolerance: float = 0.01
    precision: float = 0.001
    spacing: float = 0.05
    wall_labels: frozenset = WALL_LABELS
    ceiling_labels: frozenset = CEILING_LABELS
    strict: bool = False

    def __post_init__(self):
        limits = {
            "contact_tolerance": (0.0, 10.0),
            "float_tolerance": (0.0, 10.0),
            "precision": (1e-5, 0.1),
            "spacing": (1e-3, 10.0),
        }
        for name, (low, high) in limits.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
                raise Sq2imgError(f"`{name}` must be a number of metres in [{low:g}, {high:g}], got {value!r}")
        if not isinstance(self.strict, bool):
            raise Sq2imgError(f"`strict` must be True or False, got {self.strict!r}")
        if self.precision > self.spacing:
            raise Sq2imgError(f"`precision` ({self.precision:g} m) must not exceed `spacing` ({self.spacing:g} m)")
        for name in ("wall_labels", "ceiling_labels"):
            labels = getattr(self, name)
            if isinstance(labels, str) or not all(isinstance(label, str) for label in labels):
                raise Sq2imgError(f"`{name}` must be a collection of label strings, got {labels!r}")
            object.__setattr__(self, name, frozenset(normalised_label(label) for label in labels))

    def floats_checked(self, obj: SceneObject) -> bool:
        """Whether ``obj`` must rest on something: not the room shell, nor mounted on a wall or ceiling.

        Its ``mount`` decides when set (``"floor"``: checked, ``"wall"``/``"ceiling"``: exempt), else its label.
        """
        if obj.mount is not None:
            return obj.mount == "floor"
        label = normalised_label(obj.label)
        return label not in SHELL_LABELS | self.wall_labels | self.ceiling_labels


# -- the scene as arrays ---------------------------------------------------------------------------
@dataclass(frozen=True)
class _Lengths:
    """The options' lengths in scene units."""

    contact: float
    floating: float
    precision: float
    spacing: float

    @classmethod
    def of(cls, scene, options):
        unit = scene.metres_per_unit
        values = (options.contact_tolerance, options.float_tolerance, options.precision, options.spacing)
        return cls(*(value / unit for value in values))

    @property
    def newton(self):
        """Newton steps stop below this."""
        return self.precision / 8

    @property
    def touching(self):
        """A point this close to a surface touches it."""
        return self.precision / 2


@dataclass(frozen=True)
class _Primitives:
    """Every primitive of some objects as arrays (P rows), and their surface samples (S rows).

    Primitives are grouped by object in order, and samples by primitive, so each object's primitives
    and samples are contiguous ranges.
    """

    owner: np.ndarray  # (P,) object index
    scale: np.ndarray  # (P, 3)
    exponents: np.ndarray  # (P, 2)
    rotation: np.ndarray  # (P, 3, 3) local to world
    translation: np.ndarray  # (P, 3)
    low: np.ndarray  # (P, 3) world bounds
    high: np.ndarray
    step: np.ndarray  # (P,) the largest lattice cell: the distance between neighbouring samples
    starts: np.ndarray  # (objects + 1,) primitives of object k are starts[k]:starts[k + 1]
    points: np.ndarray  # (S, 3) world samples
    normals: np.ndarray  # (S, 3) outward unit normals
    local: np.ndarray  # (S, 3) the samples in their primitive's frame
    of: np.ndarray  # (S,) primitive of each sample
    first: np.ndarray  # (P + 1,) samples of primitive p are first[p]:first[p + 1]

    def primitives_of(self, obj):
        return np.arange(self.starts[obj], self.starts[obj + 1])

    def samples_of(self, obj):
        return np.arange(self.first[self.starts[obj]], self.first[self.starts[obj + 1]])

    def bounds_of(self, objects):
        """(2, 3) box of the objects (indices)."""
        rows = np.concatenate([self.primitives_of(obj) for obj in objects])
        return np.stack([self.low[rows].min(axis=0), self.high[rows].max(axis=0)])

    def to_local(self, points, rows):
        """World points (N, 3) into the frames of primitives ``rows`` (N,)."""
        return np.einsum("nji,nj->ni", self.rotation[rows], points - self.translation[rows])

    def to_world(self, points, rows):
        return np.einsum("nij,nj->ni", self.rotation[rows], points) + self.translation[rows]

    def moved(self, objects, offset):
        """These primitives with the objects ``objects`` translated by ``offset`` (3,)."""
        rows = np.isin(self.owner, objects)
        samples = rows[self.of]
        shift = lambda a, mask: a + np.where(mask[:, None], offset, 0.0)  # noqa: E731
        changes = {"translation": shift(self.translation, rows), "low": shift(self.low, rows)}
        changes.update(high=shift(self.high, rows), points=shift(self.points, samples))
        return dataclasses.replace(self, **changes)


@functools.lru_cache(maxsize=512)
def _lattice(cells):
    """Points of the surface of the cube ``[-1, 1]^3`` on a grid of ``cells = (n1, n2, n3)`` cells per axis."""
    axes = [np.linspace(-1.0, 1.0, n + 1) for n in cells]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    grid = grid[np.any(np.abs(grid) == 1.0, axis=1)]
    grid.setflags(write=False)
    return grid


@functools.lru_cache(maxsize=4096)
def _local_samples(scale, exponents, spacing):
    """Surface samples of one primitive in its frame, their unit normals and the lattice's largest cell.

    Cached: edits and checks of one scene meet the same primitives again and again.
    """
    size = np.array(scale)
    cells = np.clip(2 * np.ceil(size / spacing), 2, MAX_CELLS).astype(int)
    local = superquadric.project_to_surface(_lattice(tuple(cells.tolist())) * size, size, exponents)
    normals = _unit(superquadric.gauge_gradient(local, size, exponents)[1])
    for array in (local, normals):
        array.setflags(write=False)
    return local, normals, float((2 * size / cells).max())


def clear_sample_cache() -> None:
    """Forget the cached surface samples of primitives (what the first check of a new scene pays again)."""
    _local_samples.cache_clear()


def _primitives(objects, spacing):
    """The :class:`_Primitives` of ``objects`` with samples about ``spacing`` scene units apart."""
    rows = [p for obj in objects for p in obj.primitives]
    per_object = [len(obj.primitives) for obj in objects]
    owner = np.repeat(np.arange(len(objects)), per_object)
    scale = np.array([p.scale for p in rows], dtype=np.float64).reshape(-1, 3)
    exponents = np.array([p.exponents for p in rows], dtype=np.float64).reshape(-1, 2)
    rotation = quaternion_to_matrix(np.array([p.rotation for p in rows], dtype=np.float64).reshape(-1, 4))
    translation = np.array([p.translation for p in rows], dtype=np.float64).reshape(-1, 3)
    box = superquadric.bounds(scale, exponents, rotation, translation).reshape(-1, 2, 3)
    samples = [_local_samples(p.scale, p.exponents, spacing) for p in rows]
    counts = np.array([len(local) for local, _, _ in samples], dtype=int)
    of = np.repeat(np.arange(len(rows)), counts)
    local = np.concatenate([local for local, _, _ in samples]) if rows else np.zeros((0, 3))
    normals = np.concatenate([normal for _, normal, _ in samples]) if rows else np.zeros((0, 3))
    normals = np.einsum("nij,nj->ni", rotation[of], normals)
    points = np.einsum("nij,nj->ni", rotation[of], local) + translation[of]
    step = np.array([cell for _, _, cell in samples], dtype=np.float64)
    starts = np.concatenate([[0], np.cumsum(per_object)]).astype(int)
    first = np.concatenate([[0], np.cumsum(counts)]).astype(int)
    placed = (owner, scale, exponents, rotation, translation, box[:, 0], box[:, 1], step, starts)
    return _Primitives(*placed, points, normals, local, of, first)


def _unit(vectors):
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return np.divide(vectors, norm, out=np.zeros_like(vectors), where=norm > 0)


def _object_bounds(prims, count):
    """(count, 3) lows and highs of the objects."""
    low = np.full((count, 3), np.inf)
    high = np.full((count, 3), -np.inf)
    np.minimum.at(low, prims.owner, prims.low)
    np.maximum.at(high, prims.owner, prims.high)
    return low, high


# -- rays and depths in the local frames ------------------------------------------------------------
def _slab(q0, d, scale):
    """``(near, far)`` where the lines ``q0 + t d`` cross the boxes ``[-scale, scale]`` (empty: near > far)."""
    parallel = d == 0
    t1 = np.divide(-scale - q0, d, out=np.zeros(d.shape), where=~parallel)
    t2 = np.divide(scale - q0, d, out=np.zeros(d.shape), where=~parallel)
    within = np.abs(q0) <= scale
    low = np.where(parallel, np.where(within, -np.inf, np.inf), np.minimum(t1, t2))
    high = np.where(parallel, np.where(within, np.inf, -np.inf), np.maximum(t1, t2))
    return low.max(axis=-1), high.min(axis=-1)


def _newton(q0, d, scale, exponents, start, stop, sense, tolerance):
    """Where ``q0 + t d`` first meets the surface (``G = 1``) going from ``start`` towards ``stop``.

    ``sense`` is +1 (entering: t grows from a point outside) or -1 (leaving: t shrinks from the exit of
    the bounding box). On a convex primitive G is convex along the line, so Newton's steps from the
    outside approach the root monotonically; a step the wrong way or past ``stop`` means no root.

    Returns
    -------
    (N,) ndarray
        ``t`` of the root, ``inf`` where there is none.
    """
    t = np.array(start, dtype=np.float64)
    found = np.full(len(t), np.inf)
    active = np.flatnonzero(np.isfinite(t) & (sense * (stop - t) >= 0))
    for _ in range(_NEWTON_STEPS):
        if not active.size:
            break
        now = t[active]
        point = q0[active] + now[:, None] * d[active]
        gauge, gradient = superquadric.gauge_gradient(point, scale[active], exponents[active])
        slope = np.einsum("ni,ni->n", gradient, d[active])
        excess = gauge - 1.0
        moving = sense * slope < 0
        step = np.divide(-excess, slope, out=np.zeros(len(slope)), where=moving)
        there = excess <= 0
        moving &= np.isfinite(step)
        new = now + np.where(moving, step, 0.0)
        past = sense * (new - stop[active]) > 0
        hit = there | (moving & ~past & (np.abs(step) <= tolerance))
        found[active[hit]] = np.where(there, now, new)[hit]
        t[active] = new
        active = active[~hit & moving & ~past]
    return found


def _exit(q, d, scale, exponents, tolerance):
    """Distance from inside points ``q`` along unit directions ``d`` to the surface (local frames)."""
    _, far = _slab(q, d, scale)
    return _newton(q, d, scale, exponents, far, np.zeros(len(q)), -1, tolerance)


def _depth(q, scale, exponents, tolerance):
    """Distance from local points inside primitives to their surfaces (0 for points outside).

    The shortest of the exits along the six local axes (exact for box-like primitives), the radial
    direction and the normal, improved by two foot-point iterations (the exit along the surface
    normal at the exit point found), which converge to the nearest point of a smooth convex surface.
    """
    gauge, gradient = superquadric.gauge_gradient(q, scale, exponents)
    inside = gauge < 1.0
    depth = np.zeros(len(q))
    if not inside.any():
        return depth
    q, scale, exponents = q[inside], scale[inside], exponents[inside]
    n = len(q)
    radial, normal = _unit(q), _unit(gradient[inside])
    normal = np.where(np.linalg.norm(normal, axis=1, keepdims=True) > 0, normal, (0.0, 0.0, 1.0))
    radial = np.where(np.linalg.norm(radial, axis=1, keepdims=True) > 0, radial, normal)
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    directions = np.concatenate([np.broadcast_to(axes[:, None], (6, n, 3)), radial[None], normal[None]])
    ways = len(directions)
    tiled = lambda a: np.broadcast_to(a, (ways,) + a.shape).reshape(-1, a.shape[-1])  # noqa: E731
    exits = _exit(tiled(q), directions.reshape(-1, 3), tiled(scale), tiled(exponents), tolerance).reshape(ways, n)
    best = exits.argmin(axis=0)
    distance = exits[best, np.arange(n)]
    direction = directions[best, np.arange(n)]
    for _ in range(2):
        foot = q + np.where(np.isfinite(distance), distance, 0.0)[:, None] * direction
        along = _unit(superquadric.gauge_gradient(foot, scale, exponents)[1])
        along = np.where(np.linalg.norm(along, axis=1, keepdims=True) > 0, along, direction)
        again = _exit(q, along, scale, exponents, tolerance)
        better = again < distance
        distance = np.where(better, again, distance)
        direction = np.where(better[:, None], along, direction)
    depth[inside] = np.where(np.isfinite(distance), distance, 0.0)
    return depth


# -- rays between objects ----------------------------------------------------------------------------
def _cast(prims, origins, directions, rows, limit, lengths, inside_holds=False):
    """Rays from world ``origins`` (N, 3) along unit ``directions`` (N, 3) into primitives ``rows`` (N,).

    A ray starting on the surface of its primitive (within ``lengths.touching``) counts as a contact
    at distance 0 when it goes into it (against the normal there), and as no contact when it goes
    along it or out, so that what an object touches stops it moving into it but not sliding along
    it. A ray starting deeper inside is no contact either (what already interpenetrates does not
    hold an object in place), unless ``inside_holds``: then it is one at 0 too when it goes in.

    Returns
    -------
    (N,) ndarray
        Where each ray enters its primitive within ``limit`` (scene units), ``inf`` where it does not.
    """
    q0 = prims.to_local(origins, rows)
    d = np.einsum("nji,nj->ni", prims.rotation[rows], directions)
    scale, exponents = prims.scale[rows], prims.exponents[rows]
    gauge, gradient = superquadric.gauge_gradient(q0, scale, exponents)
    norm = np.linalg.norm(gradient, axis=1)
    outside = gauge - 1.0 > lengths.touching * norm
    touching = ~outside & (gauge - 1.0 >= -lengths.touching * norm)
    into = np.einsum("ni,ni->n", gradient, d) < -FACING * norm
    near, far = _slab(q0, d, scale)
    start = np.maximum(near, 0.0)
    start = np.where(outside & (far >= start) & (start <= limit), start, np.inf)
    distance = _newton(q0, d, scale, exponents, start, np.minimum(far, limit), +1, lengths.newton)
    holding = ~outside if inside_holds else touching
    return np.where(holding & into, 0.0, distance)


def _segment_pairs(origins, direction, limit, prims, candidates):
    """``(sample, primitive)`` index pairs whose segment ``origin + [0, limit] direction`` meets the primitive's box."""
    if not len(origins) or not len(candidates):
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    ends = origins + limit * direction
    low, high = np.minimum(origins, ends), np.maximum(origins, ends)
    box_low, box_high = prims.low[candidates], prims.high[candidates]
    near = np.flatnonzero(np.all((low <= box_high.max(axis=0)) & (high >= box_low.min(axis=0)), axis=1))
    meets = np.all((low[near, None] <= box_high[None]) & (high[near, None] >= box_low[None]), axis=-1)
    sample, which = np.nonzero(meets)
    return near[sample], candidates[which]


def _rays(prims, pairs, direction, limit):
    """The rays of sweeps along ``direction`` (3,), for ``pairs`` of ``(group, mover, target)`` objects.

    Rays go along ``direction`` from the mover's samples facing it into the target's primitives,
    and back from the target's samples facing the other way into the mover's, where their segment
    of length ``limit`` meets the primitive's box. Returns ``(samples, rows, signs, groups)``.
    """
    parts = []
    for group, mover, target in pairs:
        for sign, source, into in ((1.0, mover, target), (-1.0, target, mover)):
            samples = prims.samples_of(source)
            samples = samples[prims.normals[samples] @ (sign * direction) > FACING]
            pair, row = _segment_pairs(prims.points[samples], sign * direction, limit, prims, prims.primitives_of(into))
            parts.append((samples[pair], row, np.full(len(pair), sign), np.full(len(pair), group)))
    if not parts:
        return tuple(np.zeros(0, dtype=kind) for kind in (int, int, float, int))
    return tuple(np.concatenate(column) for column in zip(*parts, strict=True))


def _touched(prims, samples, rows, signs):
    """The object each ray touches: its primitive's going forward, its sample's going back."""
    return np.where(signs > 0, prims.owner[rows], prims.owner[prims.of[samples]])


@dataclass(frozen=True)
class _Hit:
    """The closest contact of a sweep: its distance (``inf``: none) and the object touched (-1: none)."""

    distance: float
    target: int


def _sweep(prims, movers, targets, direction, limit, lengths):
    """How far the objects ``movers`` can move together along unit ``direction`` before touching ``targets``.

    Every contact within ``limit`` is found from the samples; the closest few are refined by a
    search on the surfaces, to within ``lengths.precision``.
    """
    low, high = prims.bounds_of(movers)
    swept_low = np.minimum(low, low + limit * direction) - lengths.touching
    swept_high = np.maximum(high, high + limit * direction) + lengths.touching
    box_low, box_high = _object_bounds(prims, len(prims.starts) - 1)
    near = [t for t in targets if np.all(box_low[t] <= swept_high) and np.all(box_high[t] >= swept_low)]
    pairs = [(0, m, t) for m in movers for t in near if t != m]
    samples, rows, signs, _ = _rays(prims, pairs, direction, limit)
    if not len(rows):
        return _Hit(math.inf, -1)
    distance = _cast(prims, prims.points[samples], signs[:, None] * direction, rows, limit, lengths)
    order = np.argsort(distance, kind="stable")
    if not np.isfinite(distance[order[0]]):
        return _Hit(math.inf, -1)
    chosen = _distinct(order[np.isfinite(distance[order])], prims.of[samples], rows, signs)
    refined = _refine_rays(prims, samples[chosen], rows[chosen], signs[chosen], direction, limit, lengths)
    refined = np.minimum(refined, distance[chosen])
    best = int(np.argmin(refined))
    return _Hit(float(refined[best]), int(_touched(prims, samples[chosen], rows[chosen], signs[chosen])[best]))


def _distinct(order, *keys):
    """The first :data:`_REFINED` indices of ``order`` whose ``keys`` differ (one candidate per primitive pair)."""
    seen, chosen = set(), []
    for k in order:
        key = tuple(int(column[k]) for column in keys)
        if key not in seen:
            seen.add(key)
            chosen.append(k)
            if len(chosen) == _REFINED:
                break
    return np.array(chosen, dtype=int)


# -- local search on a primitive's surface -------------------------------------------------------------
def _tangents(prims, rows, q):
    """Two unit tangents (N, 3) each of the surfaces of primitives ``rows`` at local points ``q``."""
    _, gradient = superquadric.gauge_gradient(q, prims.scale[rows], prims.exponents[rows])
    normal = _unit(gradient)
    helper = np.eye(3)[np.argmin(np.abs(normal), axis=1)]
    first = _unit(np.cross(normal, helper))
    return first, np.cross(normal, first)


def _surface_search(prims, rows, q, objective, precision):
    """Maximise ``objective(q, which)`` over the surfaces of primitives ``rows`` from their local points ``q``.

    A compass search: eight neighbours in the tangent plane, pushed radially back onto the surface;
    move to the best, else halve the step, from the sample spacing down to ``precision``. Where
    every neighbour is as good to within ``precision`` (a flat contact: a box on a table), the
    search stops at once. ``objective`` takes local points (M, 3) and the candidate each belongs to (M,).
    """
    q = np.array(q, dtype=np.float64)
    value = objective(q, np.arange(len(q)))
    size = prims.step[rows].copy()
    angles = np.arange(8) * (np.pi / 4)
    for _ in range(_SEARCH_STEPS):
        active = np.flatnonzero(size > precision)
        if not active.size:
            break
        first, second = _tangents(prims, rows[active], q[active])
        offsets = np.cos(angles)[:, None, None] * first + np.sin(angles)[:, None, None] * second
        moved = (q[active][None] + size[active][None, :, None] * offsets).reshape(-1, 3)
        r = np.tile(rows[active], 8)
        moved = superquadric.project_to_surface(moved, prims.scale[r], prims.exponents[r]).reshape(8, -1, 3)
        values = objective(moved.reshape(-1, 3), np.tile(active, 8)).reshape(8, -1)
        best = np.argmax(values, axis=0)
        gain = values[best, np.arange(len(active))]
        better = gain > value[active]
        flat = np.all(np.abs(values - value[active]) <= precision, axis=0)
        q[active[better]] = moved[best, np.arange(len(active))][better]
        value[active[better]] = gain[better]
        size[active[~better]] /= 2
        size[active[flat & ~better]] = 0.0
    return value


def _refine_rays(prims, samples, rows, signs, direction, limit, lengths):
    """Shortest ray distances near the given rays, by a search over their source primitive's surface."""
    sources = prims.of[samples]
    d = signs[:, None] * direction

    def objective(q, which):
        origins = prims.to_world(q, sources[which])
        return -_cast(prims, origins, d[which], rows[which], limit, lengths)

    return -_surface_search(prims, sources, prims.local[samples], objective, lengths.precision / 2)


# -- penetration --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Interpenetration:
    """Two objects, one's surface inside the other by ``depth`` (scene units)."""

    first: str
    second: str
    depth: float


@dataclass(frozen=True)
class Floating:
    """An object ``gap`` (scene units) above ``below``, the id of the object under it (None: the floor plane)."""

    object: str
    gap: float
    below: str | None


def _penetrations(prims, pairs, lengths, refine_above):
    """Penetration depth of each object pair ``(i, j)`` (0 where their surfaces do not cross).

    Pairs whose sampled depth exceeds ``refine_above`` are refined by a search on the surfaces.
    """
    parts = []
    for k, (i, j) in enumerate(pairs):
        for source, other in ((i, j), (j, i)):
            samples = prims.samples_of(source)
            into = prims.primitives_of(other)
            low, high = prims.low[into], prims.high[into]
            points = prims.points[samples]
            samples = samples[np.all((points >= low.min(axis=0)) & (points <= high.max(axis=0)), axis=1)]
            points = prims.points[samples][:, None]
            s, p = np.nonzero(np.all((points >= low[None]) & (points <= high[None]), axis=-1))
            parts.append((samples[s], into[p], np.full(len(s), k)))
    depth = np.zeros(len(pairs))
    if not parts:
        return depth
    samples, rows, pair = (np.concatenate(column) for column in zip(*parts, strict=True))
    values = _depth(
        prims.to_local(prims.points[samples], rows), prims.scale[rows], prims.exponents[rows], lengths.newton
    )
    np.maximum.at(depth, pair, values)
    chosen = []
    for k in np.flatnonzero(depth > refine_above):
        mine = np.flatnonzero((pair == k) & (values > 0))
        chosen.extend(_distinct(mine[np.argsort(-values[mine], kind="stable")], prims.of[samples], rows))
    if chosen:
        chosen = np.array(chosen, dtype=int)
        np.maximum.at(depth, pair[chosen], _refine_depths(prims, samples[chosen], rows[chosen], lengths))
    return depth


def _refine_depths(prims, samples, rows, lengths):
    """Deepest points near the given samples: a search over their primitive's surface for the depth in ``rows``."""
    sources = prims.of[samples]

    def objective(q, which):
        target = rows[which]
        inner = prims.to_local(prims.to_world(q, sources[which]), target)
        return _depth(inner, prims.scale[target], prims.exponents[target], lengths.newton)

    return _surface_search(prims, sources, prims.local[samples], objective, lengths.precision / 2)


def _candidate_pairs(low, high, margin, keep):
    """Object pairs ``(i, j)``, i < j, whose boxes (grown by ``margin``) overlap and where ``keep[i, j]``."""
    overlap = np.all((low[:, None] - margin <= high[None]) & (high[:, None] + margin >= low[None]), axis=-1)
    i, j = np.nonzero(np.triu(overlap & keep, k=1))
    return list(zip(i.tolist(), j.tolist(), strict=True))


def penetration_depth(scene: Scene, first: str, second: str, options: ContactOptions | None = None) -> float:
    """How deep the surfaces of two objects go into each other (scene units; 0 when apart or touching).

    The deepest point of either object's surface inside the other, its depth being its distance to
    the other's surface, to within ``options.precision``.

    Parameters
    ----------
    scene : Scene
    first, second : str
        Object ids.
    options : ContactOptions, optional
    """
    options = options or ContactOptions()
    lengths = _Lengths.of(scene, options)
    prims = _primitives([scene.object(first), scene.object(second)], lengths.spacing)
    return float(_penetrations(prims, [(0, 1)], lengths, refine_above=0.0)[0])


# -- what is below ------------------------------------------------------------------------------------
_UP_AXIS = {"z": 2, "y": 1}


def _floor_tops(scene, box_high, exclude):
    """Heights (along up) of the tops of the objects labelled floor, other than ``exclude``."""
    axis = _UP_AXIS[scene.up]
    return [
        float(box_high[k, axis])
        for k, obj in enumerate(scene.objects)
        if k not in exclude and normalised_label(obj.label) == "floor"
    ]


def _sunk_into(prims, index, box_low, box_high, axis, lengths):
    """An object lower than object ``index`` (its top below this one's) that this one is sunk into, or -1."""
    lower = [
        (index, j)
        for j in range(len(box_low))
        if j != index
        and box_high[j, axis] < box_high[index, axis]
        and np.all(box_low[j] <= box_high[index])
        and np.all(box_high[j] >= box_low[index])
    ]
    depth = _penetrations(prims, lower, lengths, refine_above=math.inf)
    return lower[int(np.argmax(depth))][1] if len(lower) and depth.max() > lengths.contact else -1


def _gap(scene, prims, index, lengths):
    """How far object ``index`` can move down before it rests on something: ``(distance, object index)``.

    The object is -1 for a floor plane (nothing below, but a floor object's top below the object's
    lowest point), and the distance None when there is neither. An object sunk into a lower one by
    more than the contact tolerance rests in it (distance 0): its interpenetration is the problem.
    """
    up, axis = scene.up_vector, _UP_AXIS[scene.up]
    box_low, box_high = _object_bounds(prims, len(scene.objects))
    sunk = _sunk_into(prims, index, box_low, box_high, axis, lengths)
    if sunk >= 0:
        return 0.0, sunk
    lowest = box_low[index, axis]
    limit = lowest - box_low[:, axis].min() + lengths.spacing
    others = [k for k in range(len(scene.objects)) if k != index]
    hit = _sweep(prims, [index], others, -up, limit, lengths)
    if math.isfinite(hit.distance):
        return hit.distance, hit.target
    below = [h for h in _floor_tops(scene, box_high, {index}) if h <= lowest + lengths.touching]
    if below:
        return max(lowest - max(below), 0.0), -1
    return None, -1


def gap_below(scene: Scene, object_id: str, options: ContactOptions | None = None) -> tuple[float | None, str | None]:
    """How far an object is above what is below it, along the scene's up axis.

    From the object's footprint (every sample of its surface facing down, and the samples of what is
    below facing up), not its centre: the distance it can move down before it touches another
    object, or, where nothing is below it, the top of an object labelled floor taken as a plane.

    Returns
    -------
    (float or None, str or None)
        The gap in scene units (0 when it rests on or in something; None when there is nothing below
        and no floor) and the id of the object below (None for the floor plane or nothing).
    """
    options = options or ContactOptions()
    lengths = _Lengths.of(scene, options)
    prims = _primitives(scene.objects, lengths.spacing)
    distance, below = _gap(scene, prims, scene.ids.index(scene.object(object_id).id), lengths)
    return distance, (scene.objects[below].id if below >= 0 else None)


def _floating(scene, prims, options, lengths):
    """The :class:`Floating` objects: checked ones with nothing within the float tolerance below them."""
    count = len(scene.objects)
    up, axis = scene.up_vector, _UP_AXIS[scene.up]
    checked = [k for k, obj in enumerate(scene.objects) if options.floats_checked(obj)]
    limit = lengths.floating + lengths.touching
    low, high = _object_bounds(prims, count)
    reach = low.copy()
    reach[:, axis] -= limit  # the space each object's footprint sweeps looking for support
    margin = lengths.touching
    near = np.all((reach[:, None] <= high[None] + margin) & (high[:, None] >= low[None] - margin), axis=-1)
    np.fill_diagonal(near, False)
    pairs = [(c, c, j) for c in checked for j in np.flatnonzero(near[c]).tolist()]
    samples, rows, signs, groups = _rays(prims, pairs, -up, limit)
    supported = np.zeros(count, dtype=bool)
    if len(rows):
        distance = _cast(prims, prims.points[samples], signs[:, None] * -up, rows, limit, lengths, inside_holds=True)
        supported[groups[distance <= limit]] = True
    floors = [k for k, obj in enumerate(scene.objects) if normalised_label(obj.label) == "floor"]
    found = []
    for c in checked:
        if supported[c] or any(abs(low[c, axis] - high[k, axis]) <= limit for k in floors if k != c):
            continue
        gap, below = _gap(scene, prims, c, lengths)
        if gap is not None and gap > lengths.floating:
            found.append(Floating(scene.objects[c].id, gap, scene.objects[below].id if below >= 0 else None))
    return found


# -- checking a scene ----------------------------------------------------------------------------------
def _length(metres):
    return f"{metres * 100:.1f} cm" if abs(metres) < 1 else f"{metres:.2f} m"


@dataclass(frozen=True)
class PhysicsReport:
    """What :func:`check_physics` found: interpenetrating pairs and floating objects.

    Attributes
    ----------
    interpenetrations : tuple of Interpenetration
        In scene order of the pairs.
    floating : tuple of Floating
    metres_per_unit : float
        The scene's unit, to print lengths in metres.
    options : ContactOptions
    """

    interpenetrations: tuple = ()
    floating: tuple = ()
    metres_per_unit: float = 1.0
    options: ContactOptions = field(default_factory=ContactOptions)

    @property
    def problems(self) -> list[tuple[tuple, str]]:
        """``(key, line)`` of every problem; the key (``("floats", id)``, ``("interpenetrate", a, b)``) names it."""
        unit = self.metres_per_unit
        contact = _length(self.options.contact_tolerance)
        out: list[tuple[tuple, str]] = []
        for pair in self.interpenetrations:
            line = (
                f"{pair.first} and {pair.second} interpenetrate by {_length(pair.depth * unit)}"
                f" (more than the {contact} tolerance); move one out of the other"
            )
            out.append((("interpenetrate", pair.first, pair.second), line))
        tolerance = _length(self.options.float_tolerance)
        for item in self.floating:
            below = repr(item.below) if item.below is not None else "the floor"
            line = (
                f"{item.object} floats {_length(item.gap * unit)} above {below} (more than the {tolerance}"
                f' tolerance); drop it, or give it "mount": "wall" or "ceiling" if it hangs'
            )
            out.append((("floats", item.object), line))
        return out

    def lines(self) -> list[str]:
        """One line per problem."""
        return [line for _, line in self.problems]

    @property
    def objects(self) -> set[str]:
        """Ids of the objects that interpenetrate another or float."""
        ids = {item.object for item in self.floating}
        return ids | {i for pair in self.interpenetrations for i in (pair.first, pair.second)}

    def summary(self) -> str:
        """``N objects interpenetrate, M float`` as one line."""
        crossing = {i for pair in self.interpenetrations for i in (pair.first, pair.second)}
        contact, floating = _length(self.options.contact_tolerance), _length(self.options.float_tolerance)
        return (
            f"{len(crossing)} objects interpenetrate (by more than {contact}),"
            f" {len(self.floating)} float (more than {floating} above what is below them)"
        )


def check_physics(scene: Scene, options: ContactOptions | None = None) -> PhysicsReport:
    """Every pair of objects that interpenetrate and every object that floats, beyond the tolerances.

    Pairs are pruned by their bounding boxes first, so a room costs what touches. Pairs of room-shell
    objects (labels floor, wall, ceiling: walls meet the floor and each other) are not checked;
    the shell and mounted objects (:meth:`ContactOptions.floats_checked`) are not checked for floating.

    Parameters
    ----------
    scene : Scene
    options : ContactOptions, optional

    Returns
    -------
    PhysicsReport
    """
    options = options or ContactOptions()
    lengths = _Lengths.of(scene, options)
    count = len(scene.objects)
    prims = _primitives(scene.objects, lengths.spacing)
    low, high = _object_bounds(prims, count)
    shell = np.array([normalised_label(obj.label) in SHELL_LABELS for obj in scene.objects], dtype=bool)
    pairs = _candidate_pairs(low, high, lengths.touching, ~(shell[:, None] & shell[None]))
    depth = _penetrations(prims, pairs, lengths, refine_above=lengths.contact / 2)
    ids = scene.ids
    crossing = tuple(
        Interpenetration(ids[i], ids[j], float(d))
        for (i, j), d in zip(pairs, depth, strict=True)
        if d > lengths.contact
    )
    floating = tuple(_floating(scene, prims, options, lengths))
    return PhysicsReport(crossing, floating, scene.metres_per_unit, options)


# -- edits that rest objects on others ----------------------------------------------------------------
class NothingBelowError(Sq2imgError):
    """``drop`` of an object with nothing below it and no floor."""


def drop(scene: Scene, ids: Sequence[str], options: ContactOptions | None = None) -> Scene:
    """Lower each object along the up axis until it rests on the first surface below it, or the floor.

    Objects are dropped one by one from the lowest, so one resting on another in ``ids`` lands on
    it where it landed. An object already resting on something (or in it) stays where it is.

    Parameters
    ----------
    scene : Scene
    ids : sequence of str
        Object ids (not selection patterns).
    options : ContactOptions, optional

    Returns
    -------
    Scene

    Raises
    ------
    NothingBelowError
        When an object has nothing below it and the scene has no floor (an object labelled floor).
    """
    options = options or ContactOptions()
    lengths = _Lengths.of(scene, options)
    up, axis = scene.up_vector, _UP_AXIS[scene.up]
    prims = _primitives(scene.objects, lengths.spacing)
    low, _ = _object_bounds(prims, len(scene.objects))
    order = sorted((scene.ids.index(i) for i in dict.fromkeys(ids)), key=lambda k: low[k, axis])
    for k in order:
        distance, _ = _gap(scene, prims, k, lengths)
        if distance is None:
            raise NothingBelowError(
                f"nothing below {scene.objects[k].id!r} to rest on and no floor (an object labelled floor);"
                " move it over another object or add a floor"
            )
        if distance > 0:
            scene = scene.translate([scene.objects[k].id], -distance * up)
            prims = prims.moved([k], -distance * up)
    return scene


def _indices(scene, ids):
    return [scene.ids.index(scene.object(i).id) for i in dict.fromkeys(ids)]


def _horizontal(scene):
    axis = _UP_AXIS[scene.up]
    return [i for i in range(3) if i != axis]


def _over(scene, prims, targets, point, lengths):
    """Whether the vertical line through ``point`` meets one of the objects ``targets``."""
    up, axis = scene.up_vector, _UP_AXIS[scene.up]
    rows = np.concatenate([prims.primitives_of(t) for t in targets])
    low, high = prims.bounds_of(targets)
    origin = np.array(point, dtype=np.float64)
    origin[axis] = high[axis] + lengths.spacing
    limit = high[axis] - low[axis] + 2 * lengths.spacing
    origins = np.broadcast_to(origin, (len(rows), 3))
    return bool(np.isfinite(_cast(prims, origins, np.broadcast_to(-up, (len(rows), 3)), rows, limit, lengths)).any())


def place_on(
    scene: Scene,
    ids: Sequence[str],
    targets: Sequence[str],
    at: Sequence[float] | None = None,
    options: ContactOptions | None = None,
) -> Scene:
    """Rest the objects ``ids`` (together) on the top surface of the objects ``targets``.

    Horizontally the objects keep their place when the centre of their bounds stands over one of
    the targets, else that centre goes to the centre of the targets' bounds; ``at`` gives the
    horizontal point instead (x, y for a z-up scene; x, z for a y-up one). Vertically they are
    lifted above the targets and lowered until they touch them (only them: other objects on the
    way are not considered).

    Raises
    ------
    Sq2imgError
        When ``ids`` and ``targets`` share an object, or the targets are not below the point.
    """
    options = options or ContactOptions()
    shared = sorted(set(ids) & set(targets), key=scene.ids.index)
    if shared:
        raise Sq2imgError(f"{shared[0]!r} cannot be placed on itself; name another object to place it on")
    lengths = _Lengths.of(scene, options)
    up, axis, horizontal = scene.up_vector, _UP_AXIS[scene.up], _horizontal(scene)
    prims = _primitives(scene.objects, lengths.spacing)
    movers, below = _indices(scene, ids), _indices(scene, targets)
    low, high = prims.bounds_of(movers)
    target_low, target_high = prims.bounds_of(below)
    centre, offset = (low + high) / 2, np.zeros(3)
    if at is not None:
        offset[horizontal] = np.asarray(at, dtype=np.float64) - centre[horizontal]
    elif not _over(scene, prims, below, centre, lengths):
        offset[horizontal] = ((target_low + target_high) / 2 - centre)[horizontal]
    lift = target_high[axis] - low[axis] + lengths.spacing
    offset[axis] = lift
    limit = lift + (target_high[axis] - target_low[axis]) + lengths.spacing
    hit = _sweep(prims.moved(movers, offset), movers, below, -up, limit, lengths)
    if not math.isfinite(hit.distance):
        where = ", ".join(f"{v:g}" for v in (centre + offset)[horizontal])
        names = ", ".join(scene.objects[t].id for t in below)
        raise Sq2imgError(f"{names} is not below ({where}); give a point over it with 'at X Y', or leave 'at' out")
    offset[axis] = lift - hit.distance
    return scene.translate([scene.objects[m].id for m in movers], offset)


def move_until_contact(
    scene: Scene, ids: Sequence[str], by: Sequence[float], options: ContactOptions | None = None
) -> Scene:
    """Translate the objects ``ids`` (together) by ``by``, stopping where they first touch another object.

    Objects they already touch stop them only if they move into them (a chair on the floor slides).

    Returns
    -------
    Scene
    """
    options = options or ContactOptions()
    vector = np.asarray(by, dtype=np.float64)
    length = float(np.linalg.norm(vector))
    if not math.isfinite(length) or length == 0:
        raise Sq2imgError(f"`by` must be a finite, non-zero vector to move until contact, got {tuple(vector.tolist())}")
    lengths = _Lengths.of(scene, options)
    prims = _primitives(scene.objects, lengths.spacing)
    movers = _indices(scene, ids)
    others = [k for k in range(len(scene.objects)) if k not in movers]
    hit = _sweep(prims, movers, others, vector / length, length, lengths)
    return scene.translate([scene.objects[m].id for m in movers], vector * (min(hit.distance, length) / length))


def settle(scene: Scene, options: ContactOptions | None = None) -> Scene:
    """Drop every floating object (:func:`check_physics`) onto what is below it, until none floats.

    Objects with nothing below them and no floor stay where they are.
    """
    options = options or ContactOptions()
    lengths = _Lengths.of(scene, options)
    for _ in range(len(scene.objects)):
        prims = _primitives(scene.objects, lengths.spacing)
        floating = _floating(scene, prims, options, lengths)
        if not floating:
            break
        scene = drop(scene, [item.object for item in floating], options)
    return scene
