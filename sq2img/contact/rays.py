"""Rays through superquadrics: where they enter and leave, how deep a point is inside, and sweeps between objects.

Everything in the primitives' local frames is solved through the gauge ``G = F^(e1/2)``
(:func:`sq2img.superquadric.gauge_gradient`) by Newton's method; the closest contacts are refined
by a compass search on the surfaces.
"""

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .. import superquadric
from .options import Lengths
from .samples import PrimitiveArrays, object_bounds, unit_vectors

FACING = 0.1
"""A sample faces a direction when its normal's component along it exceeds this (about 84 degrees)."""
_NEWTON_STEPS = 60
_SEARCH_STEPS = 40
_REFINED = 4  # candidates refined per measured pair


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


def inside_depth(q: np.ndarray, scale: np.ndarray, exponents: np.ndarray, tolerance: float) -> np.ndarray:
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
    radial, normal = unit_vectors(q), unit_vectors(gradient[inside])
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
        along = unit_vectors(superquadric.gauge_gradient(foot, scale, exponents)[1])
        along = np.where(np.linalg.norm(along, axis=1, keepdims=True) > 0, along, direction)
        again = _exit(q, along, scale, exponents, tolerance)
        better = again < distance
        distance = np.where(better, again, distance)
        direction = np.where(better[:, None], along, direction)
    depth[inside] = np.where(np.isfinite(distance), distance, 0.0)
    return depth


# -- rays between objects ----------------------------------------------------------------------------
def cast(
    prims: PrimitiveArrays,
    origins: np.ndarray,
    directions: np.ndarray,
    rows: np.ndarray,
    limit: float,
    lengths: Lengths,
    inside_holds: bool = False,
) -> np.ndarray:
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


def sweep_rays(
    prims: PrimitiveArrays, pairs: Sequence[tuple[int, int, int]], direction: np.ndarray, limit: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int), np.zeros(0), np.zeros(0, dtype=int)
    samples, rows, signs, groups = (np.concatenate(column) for column in zip(*parts, strict=True))
    return samples, rows, signs, groups


def _touched(prims, samples, rows, signs):
    """The object each ray touches: its primitive's going forward, its sample's going back."""
    return np.where(signs > 0, prims.owner[rows], prims.owner[prims.of[samples]])


@dataclass(frozen=True)
class Hit:
    """The closest contact of a sweep: its distance (``inf``: none) and the object touched (-1: none)."""

    distance: float
    target: int


def sweep(
    prims: PrimitiveArrays,
    movers: Sequence[int],
    targets: Sequence[int],
    direction: np.ndarray,
    limit: float,
    lengths: Lengths,
) -> Hit:
    """How far the objects ``movers`` can move together along unit ``direction`` before touching ``targets``.

    Every contact within ``limit`` is found from the samples; the closest few are refined by a
    search on the surfaces, to within ``lengths.precision``.
    """
    low, high = prims.bounds_of(movers)
    swept_low = np.minimum(low, low + limit * direction) - lengths.touching
    swept_high = np.maximum(high, high + limit * direction) + lengths.touching
    box_low, box_high = object_bounds(prims, len(prims.starts) - 1)
    near = [t for t in targets if np.all(box_low[t] <= swept_high) and np.all(box_high[t] >= swept_low)]
    pairs = [(0, m, t) for m in movers for t in near if t != m]
    samples, rows, signs, _ = sweep_rays(prims, pairs, direction, limit)
    if not len(rows):
        return Hit(math.inf, -1)
    distance = cast(prims, prims.points[samples], signs[:, None] * direction, rows, limit, lengths)
    order = np.argsort(distance, kind="stable")
    if not np.isfinite(distance[order[0]]):
        return Hit(math.inf, -1)
    chosen = first_distinct(order[np.isfinite(distance[order])], prims.of[samples], rows, signs)
    refined = _refine_rays(prims, samples[chosen], rows[chosen], signs[chosen], direction, limit, lengths)
    refined = np.minimum(refined, distance[chosen])
    best = int(np.argmin(refined))
    return Hit(float(refined[best]), int(_touched(prims, samples[chosen], rows[chosen], signs[chosen])[best]))


def first_distinct(order: np.ndarray, *keys: np.ndarray) -> np.ndarray:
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
    normal = unit_vectors(gradient)
    helper = np.eye(3)[np.argmin(np.abs(normal), axis=1)]
    first = unit_vectors(np.cross(normal, helper))
    return first, np.cross(normal, first)


def surface_search(
    prims: PrimitiveArrays,
    rows: np.ndarray,
    q: np.ndarray,
    objective: Callable[[np.ndarray, np.ndarray], np.ndarray],
    precision: float,
) -> np.ndarray:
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
        return -cast(prims, origins, d[which], rows[which], limit, lengths)

    return -surface_search(prims, sources, prims.local[samples], objective, lengths.precision / 2)
