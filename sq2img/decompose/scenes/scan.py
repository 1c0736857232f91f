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
from sq2img.decompose.scenes.boxparts import box_parts
from sq2img.decompose.scenes.segment import Plane, point_spacing, segment_scene
from sq2img.decompose.scenes.shell import shell_objects
from sq2img.decompose.scenes.viewcheck import view_disagreement
from sq2img.decompose.settings import PRESETS, DecomposeSettings, resolve_settings
from sq2img.errors import Sq2imgError
from sq2img.scene import Scene, SceneObject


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


def decompose_clusters(
    objects: list[ObjectCloud],
    up: str = "z",
    settings: DecomposeSettings | None = None,
    parts: bool = True,
    part_tolerance: float = 1.25,
    part_settings: DecomposeSettings | None = None,
    **options: Any,
) -> Scene:
    """The scene (no cameras) of a scan's clusters, each fitted whole and, with ``parts``, as box parts.

    A cluster is fitted whole with ``settings`` and also cut into box-like parts
    (:func:`sq2img.decompose.scenes.boxparts.box_parts`, upright, within ``part_tolerance`` point spacings)
    fitted part by part (``part_settings``, as a mesh node's surfaces are); each keeps the
    fit whose depth, seen from its four sides and from above, disagrees with its points' less
    (:func:`sq2img.decompose.scenes.viewcheck.view_disagreement`; the Chamfer proxy prefers a pile of
    rounded tiles that a depth image shows wrong): parts for furniture (a bed's frame, mattress
    and headboard), the whole fit for a round cluster (a plant) that no cut makes boxes.

    Parameters
    ----------
    objects : list of sq2img.decompose.inputs.read.ObjectCloud
    up : {"z", "y"}
    settings : sq2img.decompose.settings.DecomposeSettings, optional
        For the whole fits (default the ``"large-scene"`` preset).
    parts : bool
    part_tolerance : float
        Distance (in point spacings of the cluster) within which a point lies on its part's box.
    part_settings : sq2img.decompose.settings.DecomposeSettings, optional
        For the parts (default the ``"scan-part"`` preset: one box and 5 LM iterations, grown
        where points stay far), with ``settings``' ``refine`` and ``max_primitives``.
    **options
        As for :func:`sq2img.decompose.decompose_scene` (``device``, ``progress``...).

    Returns
    -------
    sq2img.scene.Scene
        One object per cluster that kept a primitive (its id and label), no cameras.
    """
    from sq2img.decompose.pipeline import fit_objects, runtime_options  # torch

    runtime, overrides = runtime_options(options)
    whole = resolve_settings(PRESETS["large-scene"] if settings is None else settings, overrides)
    part = PRESETS["scan-part"] if part_settings is None else part_settings
    part = part.replace(refine=whole.refine, max_primitives=whole.max_primitives)
    fits = fit_objects(objects, whole, part, **runtime) if objects else []
    pieces: list[ObjectCloud | None] = []
    for o in objects if parts else []:
        labels = box_parts(o.points, part_tolerance * point_spacing(o.points), up=UP_VECTORS[up])
        pieces.append(replace(o, parts=labels) if labels.max() > 0 else None)
    cut = [k for k, o in enumerate(pieces) if o is not None]
    for k, fit in zip(cut, fit_objects([p for p in pieces if p is not None], whole, part, **runtime), strict=True):
        score = [view_disagreement(objects[k].points, f, UP_VECTORS[up]) for f in (fit, fits[k])]
        if fit and score[0] < score[1]:
            fits[k] = fit
    kept = [SceneObject(o.id, o.label, tuple(f)) for o, f in zip(objects, fits, strict=True) if f]
    return Scene(objects=tuple(kept), up=up)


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
    scene = decompose_clusters(found.objects, up=up, settings=settings, parts=parts, **options)
    return with_shell(scene, found.shell, camera_count), found
