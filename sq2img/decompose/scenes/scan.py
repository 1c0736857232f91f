"""A scene from an unlabelled scan: the room shell from its planes, objects from its clusters.

:func:`segment_scan` splits the cloud with :func:`sq2img.decompose.scenes.segment.segment_scene` and,
with ``shell=True``, turns the floor, ceiling and walls into thin boxes (:mod:`.shell`), so that a
depth image rendered from inside the room sees a room, not objects floating in a void;
:func:`decompose_scan` also decomposes the clusters and assembles the scene.
"""

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from sq2img.camera import UP_VECTORS
from sq2img.decompose.inputs.read import ObjectCloud, split_by_labels
from sq2img.decompose.scenes.boxparts import box_parts, piece_boxes, point_normals, squared_boxes
from sq2img.decompose.scenes.segment import Plane, core_plane, point_spacing, segment_scene
from sq2img.decompose.scenes.shell import SHELL_LABELS, shell_objects
from sq2img.decompose.scenes.slabs import flat_box, flat_parts
from sq2img.decompose.scenes.viewcheck import ViewCheck, fewest_primitives, fit_samples, room_views
from sq2img.decompose.settings import PRESETS, DecomposeSettings, resolve_settings
from sq2img.errors import Sq2imgError
from sq2img.scene import Primitive, Scene, SceneObject


@dataclass
class ScanSegmentation:
    """What :func:`segment_scan` found.

    Attributes
    ----------
    objects : list of sq2img.decompose.inputs.read.ObjectCloud
        One per cluster (``object_0``, ``object_1``... by decreasing size), to decompose.
    shell : list of sq2img.scene.SceneObject
        ``floor``, ``ceiling``, ``wall_0``... boxes (empty with ``shell=False``).
    planes : list of sq2img.decompose.scenes.segment.Plane
        The structural planes found (also when the shell is not kept).
    """

    objects: list[ObjectCloud]
    shell: list[SceneObject]
    planes: list[Plane]

    @property
    def has_floor(self) -> bool:
        """Whether a floor plane was found: the cloud is a room scan, not an object or a pile."""
        return any(p.label == "floor" for p in self.planes)

    def summary(self) -> str:
        """What was found, in words: ``"floor, 3 walls, 9 objects"``; ``"no floor plane (0 walls, 1 object)"``."""
        walls = _count(sum(p.label == "wall" for p in self.planes), "wall")
        objects = _count(len(self.objects), "object")
        if not self.has_floor:
            return f"no floor plane ({walls}, {objects})"
        ceiling = ["ceiling"] if any(p.label == "ceiling" for p in self.planes) else []
        return ", ".join(["floor", *ceiling, walls, objects])


def _count(count: int, noun: str) -> str:
    return f"{count} {noun}" + ("" if count == 1 else "s")


def segment_scan(
    points: ArrayLike,
    normals: ArrayLike | None = None,
    up: str = "z",
    shell: bool = True,
    min_points: int = 30,
    seed: int = 0,
) -> ScanSegmentation:
    """Split a scene cloud without instance labels into the room shell and object clouds.

    Parameters
    ----------
    points : (N, 3) array_like
        The scan, in metres for the shell's absolute sizes (2 cm thinnest box, 1 m smallest plane).
    normals : (N, 3) array_like, optional
    up : {"z", "y"}
    shell : bool
        Keep the floor, ceiling and walls as objects; ``False`` drops them.
    min_points : int
        Smallest cluster kept as an object.
    seed : int

    Returns
    -------
    ScanSegmentation

    Raises
    ------
    Sq2imgError
        When the cloud has fewer than ``min_points`` points, or neither a shell box nor an object
        is found (the message says what was).
    """
    if up not in UP_VECTORS:
        raise Sq2imgError(f"segment_scan: up={up!r}: use 'z' or 'y'")
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or not np.isfinite(points).all():
        raise Sq2imgError(f"segment_scan: points of shape {points.shape}: give finite (N, 3) coordinates")
    if len(points) < min_points:
        raise Sq2imgError(
            f"segment_scan: nothing segmentable in {len(points)} points: an object needs at least "
            f"min_points={min_points}: give a denser scan, or decompose the cloud as one object"
        )
    labels, planes = segment_scene(points, up=UP_VECTORS[up], min_points=min_points, seed=seed)
    keep = labels >= 0  # -1: floor, ceiling, walls and noise
    found = split_by_labels(points[keep], None if normals is None else np.asarray(normals)[keep], labels[keep])
    room = shell_objects(points, planes, UP_VECTORS[up]) if shell else []
    segmentation = ScanSegmentation(found, room, planes)
    if not found and not room:
        raise Sq2imgError(
            f"segment_scan: nothing segmentable in {len(points)} points: found {segmentation.summary()}, no "
            f"cluster of at least min_points={min_points} points: give a denser scan, or decompose the cloud "
            "as one object"
        )
    return segmentation


# Disagreeing share of the view check that one more primitive must buy, for a room's labelled objects
# (decompose_room: a ball as one primitive, not the 12 of a k-means start that agree a little
# better). Chosen on the labelled furniture of tuning rooms 1, 3 and 8 (sq2img.decompose.scenes.rooms,
# 37 objects, ground truth 3.6 primitives each; branch i23-rooms): 0.004 kept 7.1 primitives per
# object at a mean disagreement of 0.083, 0.01 kept 5.4 at 0.094, 0.03 kept 4.2 at 0.118. A
# segmented scan's clusters pay it too since they part touching objects and rugs (six tuning rooms
# through --segment, benchmarks/eval_rooms.py --split tuning --rooms 6 --paths segment: 6.00 %
# wrong depth and 5.6 primitives per object with 0.01, 5.94 % and 10.0 with 0; when a cluster still
# held a bed and its nightstands, 0 had been better: 4.44 against 6.49 % on tuning rooms 0 and 7).
PRIMITIVE_COST = 0.01


@dataclass(frozen=True)
class ClusterChoice:
    """How :func:`choose_fits` fitted one object.

    Attributes
    ----------
    primitives : tuple of sq2img.scene.Primitive
        The kept primitives of the chosen fit (empty where no fit kept one).
    kind : str
        The chosen fit: ``"whole"`` (the ``settings`` fit), ``"given parts"`` (a mesh node's
        surfaces), ``"one part"``, ``"box parts"`` or ``"flat box"`` (a flat thing lying level:
        :func:`sq2img.decompose.scenes.slabs.flat_box`).
    scores : dict of str to float
        Each tried fit's view disagreement plus the primitive cost of its kept primitives (the
        chosen one is the least).
    fits : dict of str to tuple of sq2img.scene.Primitive
        Each tried fit's kept primitives (``fits[kind]`` is ``primitives``).
    """

    primitives: tuple[Primitive, ...]
    kind: str
    scores: dict[str, float]
    fits: dict[str, tuple[Primitive, ...]]


def decompose_clusters(objects: list[ObjectCloud], up: str = "z", **choice: Any) -> Scene:
    """The scene (no cameras) of a scan's clusters (or a room's labelled objects), each fitted three
    ways, keeping the fit that a depth image shows best (for its primitives): :func:`choose_fits`.

    Parameters
    ----------
    objects, up
        As for :func:`choose_fits`.
    **choice
        :func:`choose_fits`' other parameters (``settings``, ``parts``, ``occluding``...) and the
        runtime options (``device``, ``progress``...).

    Returns
    -------
    sq2img.scene.Scene
        One object per cluster that kept a primitive (its id and label), no cameras.
    """
    chosen = choose_fits(objects, up, **choice)
    kept = [SceneObject(o.id, o.label, c.primitives) for o, c in zip(objects, chosen, strict=True) if c.primitives]
    return Scene(objects=tuple(kept), up=up)


def choose_fits(
    objects: list[ObjectCloud],
    up: str = "z",
    settings: DecomposeSettings | None = None,
    parts: bool = True,
    part_tolerance: float = 1.25,
    part_settings: DecomposeSettings | None = None,
    primitive_cost: float = PRIMITIVE_COST,
    occluding: ArrayLike | None = None,
    **options: Any,
) -> list[ClusterChoice]:
    """Each object fitted three ways, and the fit that a depth image shows best (for its primitives).

    Each object is fitted (1) whole with ``settings`` (or part by part with the ``"part"`` preset
    where its input tells its parts apart: a mesh node's surfaces, kept as fitted), and the others (2) as one
    part (``part_settings``: one box that LM rounds and growing extends where points stay far: a
    ball, a cushion) and, with ``parts``, (3) cut into box-like parts
    (:func:`sq2img.decompose.scenes.boxparts.box_parts`, upright, within ``part_tolerance`` point
    spacings) fitted part by part: a bed's frame, mattress and headboard; each part (and the one
    part) also offers its robust upright box beside its fit
    (:func:`sq2img.decompose.scenes.boxparts.piece_boxes`: a frame seen only from the front, which
    LM rounds off above the floor), and the pruning below keeps whichever shows better. Each fit's box-like
    primitives are stood upright and their faces put on their points' surfaces
    (:func:`sq2img.decompose.scenes.boxparts.squared_boxes`: not a wardrobe's handles), then it drops the
    primitives that do not lower its view disagreement by ``primitive_cost`` each
    (:func:`sq2img.decompose.scenes.viewcheck.fewest_primitives`), then the object keeps the fit
    whose depth, seen from its four sides and from above, disagrees with its points' least,
    counting ``primitive_cost`` per primitive (:class:`sq2img.decompose.scenes.viewcheck.ViewCheck`;
    the other objects' points near it, and the ``occluding`` points, hide what lies behind them: a
    rug under a bed, a wardrobe's back against its wall; the Chamfer proxy prefers a pile of rounded
    tiles that a depth image shows wrong). A flat thing lying level (a rug, a mat:
    :func:`sq2img.decompose.scenes.slabs.flat_box`) is only fitted as one level box and as level
    box parts. Every fit is seeded by its object's own points
    (``DecomposeSettings.independent_objects``), so an object gets the same fit whatever else is
    fitted with it.

    Parameters
    ----------
    objects : list of sq2img.decompose.inputs.read.ObjectCloud
    up : {"z", "y"}
    settings : sq2img.decompose.settings.DecomposeSettings, optional
        For the whole fits (default the ``"large-scene"`` preset).
    parts : bool
        Also fit each object without given parts as box parts.
    part_tolerance : float
        Distance (in point spacings of the cluster) within which a point lies on its part's box.
    part_settings : sq2img.decompose.settings.DecomposeSettings, optional
        For the one part and the box parts (default the ``"scan-part"`` preset: one box and 5 LM
        iterations, grown where points stay far), with ``settings``' ``refine`` and ``max_primitives``.
    primitive_cost : float
        Added to a fit's view disagreement per primitive when the fits are compared, and the least
        rise of the disagreement for which a primitive is kept (default :data:`PRIMITIVE_COST`;
        0 keeps every primitive of the fit that agrees best).
    occluding : (M, 3) array_like, optional
        Points of what is not fitted here but hides the objects (the room's floor and walls).
    **options
        As for :func:`sq2img.decompose.decompose_scene` (``device``, ``progress``...).

    Returns
    -------
    list of ClusterChoice
        One per object, in order.
    """
    from sq2img.decompose.pipeline import fit_objects, runtime_options  # torch

    runtime, overrides = runtime_options(options)
    whole = resolve_settings(PRESETS["large-scene"] if settings is None else settings, overrides)
    whole = whole.replace(independent_objects=True)
    given = PRESETS["part"].replace(refine=whole.refine, max_primitives=whole.max_primitives, independent_objects=True)
    part = PRESETS["scan-part"] if part_settings is None else part_settings
    part = part.replace(refine=whole.refine, max_primitives=whole.max_primitives, independent_objects=True)
    up_vector = UP_VECTORS[up]
    hidden = [occluders(objects, k, extra=occluding) for k in range(len(objects))]
    middle = room_middle(objects, occluding)
    normals: dict[int, np.ndarray] = {}

    def squared(k: int, fit: list[Primitive]) -> list[Primitive]:
        points = objects[k].points
        if k not in normals:
            normals[k] = point_normals(points)
        return squared_boxes(points, fit, part_tolerance * point_spacing(points), up_vector, normals[k])

    def scored(k: int, fit: list[Primitive], square: bool = True) -> tuple[tuple[Primitive, ...], float]:
        if not fit:
            return (), np.inf
        if objects[k].parts is not None:  # a mesh node's surfaces are its parts: kept as fitted
            return tuple(fit), 0.0
        if square:  # level boxes (a rug's) keep their top at their points' median height
            fit = squared(k, fit)
        views = None if middle is None else room_views(objects[k].points, middle, up_vector)
        check = ViewCheck(objects[k].points, fit, up_vector, occluders=hidden[k], directions=views)
        keep, score = fewest_primitives(check, primitive_cost)
        return tuple(p for p, kept in zip(fit, keep, strict=True) if kept), score

    # A flat thing lying level (a rug) is one level box or level box parts, not LM's tilted, thick
    # tiles whose tops stand above its own (its points then lie nearer the floor); a depth image
    # hardly tells them apart, so only level boxes are tried.
    flat = [flat_box(o.points, up_vector) if o.parts is None else None for o in objects]
    tried: list[dict[str, tuple[tuple[Primitive, ...], float]]] = [{} for _ in objects]
    for k, slab in enumerate(flat):
        if slab is not None:
            tried[k]["flat box"] = scored(k, [slab], square=False)
    rest = [k for k, slab in enumerate(flat) if slab is None]
    for k, fit in zip(
        rest, fit_objects([objects[k] for k in rest], whole, given, **runtime) if rest else [], strict=True
    ):
        tried[k]["whole" if objects[k].parts is None else "given parts"] = scored(k, fit)
    # A mesh node's surfaces are its parts; the others are also fitted as one part and as box parts.
    owners = [k for k, o in enumerate(objects) if o.parts is None and flat[k] is None]
    kinds = ["one part"] * len(owners)
    others = [replace(objects[k], parts=np.zeros(len(objects[k].points), int)) for k in owners]
    for k in [k for k, o in enumerate(objects) if o.parts is None] if parts else []:
        cut = box_parts(objects[k].points, part_tolerance * point_spacing(objects[k].points), up_vector)
        if cut.max() == 0:
            continue
        level = flat_parts(objects[k].points, cut, up_vector) if flat[k] is not None else None
        if level is not None:
            tried[k]["box parts"] = scored(k, level, square=False)
        elif flat[k] is None:
            owners.append(k)
            kinds.append("box parts")
            others.append(replace(objects[k], parts=cut))
    fitted = fit_objects(others, whole, part, **runtime) if others else []
    for k, kind, other, fit in zip(owners, kinds, others, fitted, strict=True):
        # Each part's box beside its fit: the view check keeps whichever shows better, part by part.
        assert other.parts is not None  # one part or box parts: labelled above
        tolerance = part_tolerance * point_spacing(other.points)
        tried[k][kind] = scored(k, fit + piece_boxes(other.points, other.parts, tolerance, up_vector))
    choices = []
    for fits in tried:
        kind = min(fits, key=lambda name: fits[name][1])  # the first tried on a tie: whole before parts
        scores = {name: score for name, (_, score) in fits.items()}
        choices.append(ClusterChoice(fits[kind][0], kind, scores, {name: kept for name, (kept, _) in fits.items()}))
    return choices


def room_middle(objects: Sequence[ObjectCloud], occluding: ArrayLike | None) -> np.ndarray | None:
    """The middle (3,) of the bounding box of the objects' points and the ``occluding`` ones (a room's
    walls), or None without ``occluding`` points (a pile of objects, not a room: seen from all sides)."""
    hiding = np.zeros((0, 3)) if occluding is None else np.asarray(occluding, dtype=np.float64).reshape(-1, 3)
    if not len(hiding):
        return None
    every = np.concatenate([*(o.points for o in objects), hiding])
    return 0.5 * (every.min(0) + every.max(0))


# Other objects' points within this share of an object's diagonal of its bounding box hide what
# they stand in front of, in the view check (a bed on a rug, a lamp on a nightstand).
OCCLUDER_MARGIN = 0.25


def occluders(
    objects: Sequence[ObjectCloud], k: int, margin: float = OCCLUDER_MARGIN, extra: ArrayLike | None = None
) -> np.ndarray:
    """The points (M, 3) of the objects other than ``objects[k]`` (and of ``extra``, (E, 3): a room's
    floor and walls) within ``margin`` times its bounding box's diagonal of that box."""
    points = objects[k].points
    low, high = points.min(0), points.max(0)
    reach = margin * float(np.linalg.norm(high - low))
    others = [o.points for j, o in enumerate(objects) if j != k]
    if extra is not None:
        others.append(np.asarray(extra, dtype=np.float64).reshape(-1, 3))
    if not others:
        return np.zeros((0, 3))
    near = np.concatenate(others)
    return near[((near >= low - reach) & (near <= high + reach)).all(1)]


# A scene (a labelled point cloud, a GLB's nodes) of 2 to this many objects (a room) is fitted as
# clusters (whole, one part or box parts, whichever its views agree with, few primitives where few
# fit); more (a benchmark's 50 objects) get the large-scene fit alone, for speed.
MAX_ROOM_OBJECTS = 25


def decompose_room(
    objects: list[ObjectCloud], up: str = "z", settings: DecomposeSettings | None = None, **options: Any
) -> Scene:
    """A scene's objects (instance-labelled points, mesh nodes) decomposed, with framing cameras.

    Two to :data:`MAX_ROOM_OBJECTS` objects (a room) get their labelled floor, ceiling and walls as
    shell boxes (:func:`labelled_shell`) and the rest through :func:`decompose_clusters`; any other
    count goes through :func:`sq2img.decompose.decompose_scene` (one object: the single-object
    default; 50: the large-scene fit alone).

    Parameters
    ----------
    objects : list of sq2img.decompose.inputs.read.ObjectCloud
    up : {"z", "y"}
    settings : sq2img.decompose.settings.DecomposeSettings, optional
        For the whole fits (default: the preset for the number of objects).
    **options
        As for :func:`sq2img.decompose.decompose_scene`.

    Returns
    -------
    sq2img.scene.Scene
    """
    from sq2img.decompose.pipeline import decompose_scene  # torch

    if 1 < len(objects) <= MAX_ROOM_OBJECTS:
        shell, rest = labelled_shell(objects, up)
        scene = decompose_clusters(rest, up=up, settings=settings, occluding=wall_samples(shell), **options)
        return with_shell(scene, shell)
    return decompose_scene(objects, up=up, settings=settings, **options)


# A labelled floor, ceiling or wall (a label of SHELL_LABELS) is a shell box when this share of its
# points lies within this distance (input units, metres) of its plane (the rest: the slab's edges and
# back, which a scan through the open side sees).
MIN_SHELL_SHARE = 0.6
MAX_SHELL_DISTANCE = 0.015


def labelled_shell(objects: list[ObjectCloud], up: str = "z") -> tuple[list[SceneObject], list[ObjectCloud]]:
    """A room's labelled floor, ceiling and walls as thin boxes (:mod:`.shell`, as ``--segment``'s
    shell), and the other objects.

    A scan sees a wall with holes where furniture stands before it; fitted as an object it becomes
    tiles with gaps between them, as a shell box it stays one wall. An object counts when its label
    is one of :data:`sq2img.decompose.scenes.shell.SHELL_LABELS` and :data:`MIN_SHELL_SHARE` of its
    points lie within :data:`MAX_SHELL_DISTANCE` of a plane (robust,
    :func:`sq2img.decompose.scenes.segment.core_plane`); its box keeps its id and label.

    Parameters
    ----------
    objects : list of sq2img.decompose.inputs.read.ObjectCloud
    up : {"z", "y"}

    Returns
    -------
    shell : list of sq2img.scene.SceneObject
    rest : list of sq2img.decompose.inputs.read.ObjectCloud
        The objects that are not shell boxes, in order.
    """
    inside = np.concatenate([o.points for o in objects]).mean(0)  # the room's middle: walls face it
    planar, planes, start = [], [], 0
    for o in objects:
        if o.label not in SHELL_LABELS or len(o.points) < 3:
            continue
        centre = o.points.mean(0)
        normal, offset = core_plane(o.points, np.linalg.svd(o.points - centre, full_matrices=False)[2][-1], 0.0)
        normal, offset = (normal, offset) if normal @ inside >= offset else (-normal, -offset)
        near = np.abs(o.points @ normal - offset) <= MAX_SHELL_DISTANCE  # not the slab's edge faces
        if near.mean() >= MIN_SHELL_SHARE:
            planar.append(o)
            planes.append(Plane(o.label, normal, offset, start + np.flatnonzero(near)))
            start += len(o.points)
    if not planar:
        return [], list(objects)
    boxes = shell_objects(np.concatenate([o.points for o in planar]), planes, UP_VECTORS[up])
    shell = [SceneObject(o.id, o.label, box.primitives) for o, box in zip(planar, boxes, strict=True)]
    return shell, [o for o in objects if all(o is not p for p in planar)]


# Spacing (input units, metres) of the samples of a room's walls that hide the objects' backs in the
# view check (choose_fits): a scan has no points on a wall where furniture stands before it.
WALL_SAMPLE_SPACING = 0.04


def wall_samples(shell: Sequence[SceneObject], spacing: float = WALL_SAMPLE_SPACING) -> np.ndarray:
    """Surface samples (M, 3) of the walls (label ``"wall"``) of a room's ``shell`` boxes, a few per
    ``spacing`` x ``spacing``: what no camera in the room looks through (:func:`choose_fits`'s ``occluding``)."""
    walls = [p for o in shell if o.label == "wall" for p in o.primitives]
    return fit_samples(walls, spacing)


def with_shell(scene: Scene, shell: Sequence[SceneObject], camera_count: int = 4) -> Scene:
    """``scene`` with the ``shell`` objects first and cameras framing the whole room."""
    from sq2img.decompose.pipeline import framed  # torch

    return framed(scene.replace(objects=tuple(shell) + tuple(scene.objects)), camera_count)


def decompose_scan(
    points: ArrayLike,
    normals: ArrayLike | None = None,
    up: str = "z",
    shell: bool = True,
    camera_count: int = 4,
    settings: DecomposeSettings | None = None,
    parts: bool = True,
    **options: Any,
) -> tuple[Scene, ScanSegmentation]:
    """Segment and decompose a scene cloud without instance labels.

    Parameters
    ----------
    points, normals, up, shell
        As for :func:`segment_scan`.
    camera_count : int
        Orbit cameras added besides ``"auto"``.
    settings : sq2img.decompose.settings.DecomposeSettings, optional
        For the clusters' whole fits; default the ``"large-scene"`` preset (never the
        single-object one): a scan's clusters are partial, noisy views for which the multi-start
        search costs minutes and buys little in the rendered depth.
    parts : bool
        Also fit each cluster as box parts and keep what agrees better (:func:`decompose_clusters`).
    **options
        As for :func:`sq2img.decompose.decompose_scene`.

    Returns
    -------
    scene : sq2img.scene.Scene
    segmentation : ScanSegmentation
    """
    found = segment_scan(points, normals, up=up, shell=shell)
    scene = decompose_clusters(
        found.objects, up=up, settings=settings, parts=parts, occluding=wall_samples(found.shell), **options
    )
    return with_shell(scene, found.shell, camera_count), found
