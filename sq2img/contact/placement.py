"""Edits that rest objects on others: drop, place on, move until contact, settle."""

import math
from collections.abc import Sequence

import numpy as np

from ..errors import Sq2imgError
from ..scene import Scene
from .below import UP_AXIS, floating_objects, rest_gap
from .options import ContactOptions, Lengths
from .rays import cast, sweep
from .samples import object_bounds, primitive_arrays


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
    lengths = Lengths.of(scene, options)
    up, axis = scene.up_vector, UP_AXIS[scene.up]
    prims = primitive_arrays(scene.objects, lengths.spacing)
    low, _ = object_bounds(prims, len(scene.objects))
    order = sorted((scene.ids.index(i) for i in dict.fromkeys(ids)), key=lambda k: low[k, axis])
    for k in order:
        distance, _ = rest_gap(scene, prims, k, lengths)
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
    axis = UP_AXIS[scene.up]
    return [i for i in range(3) if i != axis]


def _over(scene, prims, targets, point, lengths):
    """Whether the vertical line through ``point`` meets one of the objects ``targets``."""
    up, axis = scene.up_vector, UP_AXIS[scene.up]
    rows = np.concatenate([prims.primitives_of(t) for t in targets])
    low, high = prims.bounds_of(targets)
    origin = np.array(point, dtype=np.float64)
    origin[axis] = high[axis] + lengths.spacing
    limit = high[axis] - low[axis] + 2 * lengths.spacing
    origins = np.broadcast_to(origin, (len(rows), 3))
    return bool(np.isfinite(cast(prims, origins, np.broadcast_to(-up, (len(rows), 3)), rows, limit, lengths)).any())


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
    lengths = Lengths.of(scene, options)
    up, axis, horizontal = scene.up_vector, UP_AXIS[scene.up], _horizontal(scene)
    prims = primitive_arrays(scene.objects, lengths.spacing)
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
    hit = sweep(prims.moved(movers, offset), movers, below, -up, limit, lengths)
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
    lengths = Lengths.of(scene, options)
    prims = primitive_arrays(scene.objects, lengths.spacing)
    movers = _indices(scene, ids)
    others = [k for k in range(len(scene.objects)) if k not in movers]
    hit = sweep(prims, movers, others, vector / length, length, lengths)
    return scene.translate([scene.objects[m].id for m in movers], vector * (min(hit.distance, length) / length))


def settle(scene: Scene, options: ContactOptions | None = None) -> Scene:
    """Drop every floating object (:func:`check_physics`) onto what is below it, until none floats.

    Objects with nothing below them and no floor stay where they are.
    """
    options = options or ContactOptions()
    lengths = Lengths.of(scene, options)
    for _ in range(len(scene.objects)):
        prims = primitive_arrays(scene.objects, lengths.spacing)
        floating = floating_objects(scene, prims, options, lengths)
        if not floating:
            break
        scene = drop(scene, [item.object for item in floating], options)
    return scene
