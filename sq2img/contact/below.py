"""What is below an object: how far it can move down before it rests, and which objects float."""

import math
from dataclasses import dataclass

import numpy as np

from ..scene import Scene
from .options import ContactOptions, Lengths, normalised_label
from .penetration import penetrations
from .rays import cast, sweep, sweep_rays
from .samples import PrimitiveArrays, object_bounds, primitive_arrays


@dataclass(frozen=True)
class Floating:
    """An object ``gap`` (scene units) above ``below``, the id of the object under it (None: the floor plane)."""

    object: str
    gap: float
    below: str | None


UP_AXIS = {"z": 2, "y": 1}


def _floor_tops(scene, box_high, exclude):
    """Heights (along up) of the tops of the objects labelled floor, other than ``exclude``."""
    axis = UP_AXIS[scene.up]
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
    depth = penetrations(prims, lower, lengths, refine_above=math.inf)
    return lower[int(np.argmax(depth))][1] if len(lower) and depth.max() > lengths.contact else -1


def rest_gap(scene: Scene, prims: PrimitiveArrays, index: int, lengths: Lengths) -> tuple[float | None, int]:
    """How far object ``index`` can move down before it rests on something: ``(distance, object index)``.

    The object is -1 for a floor plane (nothing below, but a floor object's top below the object's
    lowest point), and the distance None when there is neither. An object sunk into a lower one by
    more than the contact tolerance rests in it (distance 0): its interpenetration is the problem.
    """
    up, axis = scene.up_vector, UP_AXIS[scene.up]
    box_low, box_high = object_bounds(prims, len(scene.objects))
    sunk = _sunk_into(prims, index, box_low, box_high, axis, lengths)
    if sunk >= 0:
        return 0.0, sunk
    lowest = box_low[index, axis]
    limit = lowest - box_low[:, axis].min() + lengths.spacing
    others = [k for k in range(len(scene.objects)) if k != index]
    hit = sweep(prims, [index], others, -up, limit, lengths)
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
    lengths = Lengths.of(scene, options)
    prims = primitive_arrays(scene.objects, lengths.spacing)
    distance, below = rest_gap(scene, prims, scene.ids.index(scene.object(object_id).id), lengths)
    return distance, (scene.objects[below].id if below >= 0 else None)


def floating_objects(scene: Scene, prims: PrimitiveArrays, options: ContactOptions, lengths: Lengths) -> list[Floating]:
    """The :class:`Floating` objects: checked ones with nothing within the float tolerance below them."""
    count = len(scene.objects)
    up, axis = scene.up_vector, UP_AXIS[scene.up]
    checked = [k for k, obj in enumerate(scene.objects) if options.floats_checked(obj)]
    limit = lengths.floating + lengths.touching
    low, high = object_bounds(prims, count)
    reach = low.copy()
    reach[:, axis] -= limit  # the space each object's footprint sweeps looking for support
    margin = lengths.touching
    near = np.all((reach[:, None] <= high[None] + margin) & (high[:, None] >= low[None] - margin), axis=-1)
    np.fill_diagonal(near, False)
    pairs = [(c, c, j) for c in checked for j in np.flatnonzero(near[c]).tolist()]
    samples, rows, signs, groups = sweep_rays(prims, pairs, -up, limit)
    supported = np.zeros(count, dtype=bool)
    if len(rows):
        distance = cast(prims, prims.points[samples], signs[:, None] * -up, rows, limit, lengths, inside_holds=True)
        supported[groups[distance <= limit]] = True
    floors = [k for k, obj in enumerate(scene.objects) if normalised_label(obj.label) == "floor"]
    found = []
    for c in checked:
        if supported[c] or any(abs(low[c, axis] - high[k, axis]) <= limit for k in floors if k != c):
            continue
        gap, below = rest_gap(scene, prims, c, lengths)
        if gap is not None and gap > lengths.floating:
            found.append(Floating(scene.objects[c].id, gap, scene.objects[below].id if below >= 0 else None))
    return found
