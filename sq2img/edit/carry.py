"""Carry an image already drawn into another scene state or view, through the geometry.

Every generated image comes with its render (metric z-depth, instance map, camera) and every edit
knows each object's rigid motion. :func:`carry` maps each target pixel's surface point back
through its object's motion between the two scenes, projects it into the source camera, keeps it
where the source saw that point (same object, depth within a tolerance) and samples the source
image there, bilinearly. The result says, per pixel, why anything was not carried.

>>> carried = carry(image, before_render, before, after_render, after)    # doctest: +SKIP
>>> carried.share, carried.counts()["occluded"]                            # doctest: +SKIP

Conventions are those of ``<stem>_camera.json``: ``K`` in OpenCV pixels with pixel centres at
``+0.5``, ``camera_to_world`` with OpenGL camera axes in metres, depth as z-depth in metres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import Sq2imgError
from ..io import contained
from ..limits import check_number
from ..metadata import image_sha256, open_image
from ..text import terminal_safe

if TYPE_CHECKING:
    from PIL import Image

    from ..record import ImageRecord
    from ..render import RenderResult
    from ..scene import Scene, SceneObject

# Ordered so that a pixel's code is BACKGROUND minus the number of tests it passed (see carry).
CARRIED, OCCLUDED, OUTSIDE, NEW_OBJECT, BACKGROUND = range(5)
REASONS = ("carried", "occluded", "outside source frame", "new object", "background")
"""Names of the per-pixel reason codes, indexed by code."""
DEFAULT_DEPTH_TOLERANCE = 0.01
"""Relative depth agreement (1% of the depth) for a source pixel to see the same surface point."""
SHAPE_TOLERANCE = 1e-6
"""Relative disagreement (of the object's size) between its primitives' motions that still counts as one motion."""
_OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class Carried:
    """What :func:`carry` carried into a target view.

    Attributes
    ----------
    image : (H, W, 3) uint8
        The source image sampled at each carried pixel's reprojected position; 0 elsewhere.
    mask : (H, W) bool
        True where the pixel was carried.
    reason : (H, W) uint8
        Per pixel a code of :data:`REASONS`: :data:`CARRIED`, :data:`NEW_OBJECT` (its object is
        not in the source scene, or changed shape), :data:`OCCLUDED` (hidden in the source view),
        :data:`OUTSIDE` (outside the source frame or behind its camera) or :data:`BACKGROUND`
        (the target pixel sees nothing).
    """

    image: np.ndarray
    mask: np.ndarray
    reason: np.ndarray

    @property
    def share(self) -> float:
        """Fraction of all target pixels that were carried."""
        return float(self.mask.mean()) if self.mask.size else 0.0

    def counts(self) -> dict:
        """``{reason name: pixel count}`` for every reason of :data:`REASONS`."""
        counts = np.bincount(self.reason.ravel(), minlength=len(REASONS))
        return {name: int(count) for name, count in zip(REASONS, counts, strict=True)}


# -- object motions -------------------------------------------------------------------------------
def _primitive_map(before, after):
    """(4, 4) affine taking ``before``'s surface to ``after``'s (local frames and semi-axes), scene units."""
    stretch = np.diag([*(np.asarray(after.scale) / np.asarray(before.scale)), 1.0])
    inverse = np.eye(4)
    inverse[:3, :3] = before.rotation_matrix.T
    inverse[:3, 3] = -before.rotation_matrix.T @ np.asarray(before.translation)
    return after.transform @ stretch @ inverse


def _box_corners(primitive):
    """(8, 4) homogeneous world corners of a primitive's local box ``diag(scale) [-1, 1]^3``."""
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    points = (signs * np.asarray(primitive.scale)) @ primitive.rotation_matrix.T + np.asarray(primitive.translation)
    return np.hstack([points, np.ones((8, 1))])


def object_motion(before: SceneObject, after: SceneObject, tolerance: float = SHAPE_TOLERANCE) -> np.ndarray | None:
    """The motion of one object between two scenes, or None when it changed shape.

    Parameters
    ----------
    before, after : sq2img.scene.SceneObject
        The same object (same id) in the source and the target scene.
    tolerance : float
        How far, relative to the object's size, its primitives' motions may disagree.

    Returns
    -------
    (4, 4) ndarray or None
        Affine transform in scene units taking points of ``before``'s surface to the same points
        of ``after``'s (a rigid motion, possibly with a scale: ``move``, ``rotate``, ``scale``).
        None when the primitive count or exponents differ or the primitives moved differently.
    """
    if before.primitives == after.primitives:
        return np.eye(4)
    if len(before.primitives) != len(after.primitives):
        return None
    pairs = list(zip(before.primitives, after.primitives, strict=True))
    if any(not np.allclose(a.exponents, b.exponents, rtol=0, atol=1e-12) for a, b in pairs):
        return None
    motion = _primitive_map(*pairs[0])
    for a, b in pairs[1:]:
        corners = _box_corners(a)
        size = max(float(np.ptp(_box_corners(b)[:, :3], axis=0).max()), 1e-12)
        if np.abs(corners @ (motion - _primitive_map(a, b)).T).max() > tolerance * size:
            return None
    return motion


def object_motions(source_scene: Scene, target_scene: Scene) -> dict[str, np.ndarray]:
    """Metric motions of the objects that the two scenes share and that kept their shape.

    Parameters
    ----------
    source_scene, target_scene : sq2img.scene.Scene

    Returns
    -------
    dict of str to (4, 4) ndarray
        ``{object id: transform}`` taking source world metres to target world metres; objects
        that are new, deleted or reshaped are absent.
    """
    source = {obj.id: obj for obj in source_scene.objects}
    to_source_units = np.diag([1.0 / source_scene.metres_per_unit] * 3 + [1.0])
    to_target_metres = np.diag([target_scene.metres_per_unit] * 3 + [1.0])
    motions = {}
    for obj in target_scene.objects:
        motion = object_motion(source[obj.id], obj) if obj.id in source else None
        if motion is not None:
            motions[obj.id] = to_target_metres @ motion @ to_source_units
    return motions


# -- checks ---------------------------------------------------------------------------------------
def _check_view(view, scene, name):
    """A render must show ``scene``'s objects in order (the instance indices refer to them)."""
    shown = [entry["id"] for entry in view.instance_ids]
    if shown != list(scene.ids):
        raise Sq2imgError(
            f"`{name}` render does not match `{name}_scene`: it shows objects {shown[:6]} but the scene has"
            f" {list(scene.ids)[:6]}; render {name}_scene again from the same camera"
        )
    depth, instances = np.asarray(view.depth), np.asarray(view.instances)
    if depth.ndim != 2 or depth.shape != instances.shape:
        raise Sq2imgError(
            f"`{name}` render's depth {depth.shape} and instances {instances.shape} differ in shape; pass one render"
        )
    if int(instances.max(initial=0)) > len(shown):
        raise Sq2imgError(
            f"`{name}` render's instance map has indices beyond its {len(shown)} objects; use one render's files"
        )


def _check_image(image, view):
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise Sq2imgError(f"`source_image` must be an (H, W, 3) uint8 RGB array, got {image.dtype} {image.shape}")
    if image.shape[:2] != np.asarray(view.depth).shape:
        raise Sq2imgError(
            f"`source_image` is {image.shape[1]}x{image.shape[0]} but its render is"
            f" {view.depth.shape[1]}x{view.depth.shape[0]}; pass the render the image was generated from"
        )
    return image


# -- the carry ------------------------------------------------------------------------------------
def _pixel_maps(source, target, motions):
    """Per target instance index: (n + 1, 12) float32 rows ``B (3x3), t (3)`` and the source index (n + 1,).

    For a target pixel ``(u, v)`` of depth ``z``, ``q = z B (u, v, 1) + t`` is its point in source
    pixels: ``(u' q_z, v' q_z, q_z)`` with ``q_z`` the point's source z-depth. Index 0 and objects
    without a source have source index 0.
    """
    source_index = {entry["id"]: i for i, entry in enumerate(source.instance_ids, start=1)}
    world_to_source = np.linalg.inv(np.asarray(source.camera_to_world, np.float64) @ _OPENGL_TO_OPENCV)
    target_to_world = np.asarray(target.camera_to_world, np.float64) @ _OPENGL_TO_OPENCV
    unproject = np.linalg.inv(np.asarray(target.K, np.float64))
    rows = np.zeros((len(target.instance_ids) + 1, 12), np.float64)
    indices = np.zeros(len(target.instance_ids) + 1, np.int32)
    for i, entry in enumerate(target.instance_ids, start=1):
        motion = motions.get(entry["id"])
        if motion is None or entry["id"] not in source_index:
            continue
        mapped = np.asarray(source.K, np.float64) @ (world_to_source @ np.linalg.inv(motion) @ target_to_world)[:3]
        rows[i, :9] = (mapped[:, :3] @ unproject).ravel()
        rows[i, 9:] = mapped[:, 3]
        indices[i] = source_index[entry["id"]]
    return rows.astype(np.float32), indices


def carry(
    source_image: np.ndarray,
    source: RenderResult,
    source_scene: Scene,
    target: RenderResult,
    target_scene: Scene,
    depth_tolerance: float = DEFAULT_DEPTH_TOLERANCE,
) -> Carried:
    """Carry ``source_image`` into the target view.

    Parameters
    ----------
    source_image : (Hs, Ws, 3) uint8 array
        The image drawn over ``source``.
    source, target : sq2img.render.RenderResult
        Renders (or their files read back) of ``source_scene`` and ``target_scene``: ``depth``
        (H, W) metric z-depth, ``instances`` (H, W), ``instance_ids``, ``K`` (3, 3) and
        ``camera_to_world`` (4, 4), metres. The two may differ in size and camera.
    source_scene, target_scene : sq2img.scene.Scene
        The scenes rendered; objects are matched by id, their motions taken from the primitives
        (:func:`object_motions`).
    depth_tolerance : float
        A source pixel sees the carried point when it shows the same object at a z-depth within
        this fraction of the point's depth.

    Returns
    -------
    Carried
        Of the target's size. A carried pixel's colour is the bilinear sample of the source image
        at the point's reprojected position, over those of the four neighbours that see the same
        object at that depth (plain bilinear away from silhouette edges), rounded.

    Raises
    ------
    Sq2imgError
        When a render does not show its scene's objects, or the image and its render differ in size.
    """
    image = _check_image(source_image, source)
    _check_view(source, source_scene, "source")
    _check_view(target, target_scene, "target")
    if not 0 < depth_tolerance < 1:
        raise Sq2imgError(f"`depth_tolerance` must be a fraction in (0, 1), got {depth_tolerance}")
    rows, source_indices = _pixel_maps(source, target, object_motions(source_scene, target_scene))
    instances = np.asarray(target.instances)
    z = np.asarray(target.depth, np.float32)
    hit = (instances > 0) & (z > 0) & np.isfinite(z)
    wanted = source_indices[instances]
    has_source = hit & (wanted > 0)
    in_frame, su, sv, source_depth = _reproject(rows, instances, z, has_source, np.asarray(source.depth).shape)
    colour, visible = _sample(image, source, su, sv, source_depth, wanted, in_frame, depth_tolerance)
    # every test implies the one before it, so the count of tests passed picks the reason
    passed = hit.astype(np.uint8) + has_source + in_frame + visible
    carried = np.where(visible[..., None], colour, np.uint8(0))
    return Carried(image=carried, mask=visible, reason=(BACKGROUND - passed).astype(np.uint8))


def _reproject(rows, instances, z, has_source, source_shape):
    """Source pixel coordinates ``(su, sv)`` (H, W), pixel centres at integers, and z-depth of each target pixel.

    Returns ``in_frame`` (H, W) bool (the point lies in the source frame, in front of its camera)
    and ``su``, ``sv``, ``source_depth`` (H, W) float32, zero where not ``in_frame``.
    """
    height, width = z.shape
    source_height, source_width = source_shape
    c = np.take(rows.T, instances, axis=1)  # (12, H, W)
    u = np.arange(width, dtype=np.float32) + np.float32(0.5)
    v = (np.arange(height, dtype=np.float32) + np.float32(0.5))[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        q = [z * (c[3 * r] * u + c[3 * r + 1] * v + c[3 * r + 2]) + c[9 + r] for r in range(3)]
        su, sv = q[0] / q[2], q[1] / q[2]
        in_frame = has_source & (q[2] > 0) & (su >= 0) & (su < source_width) & (sv >= 0) & (sv < source_height)
    zero = np.float32(0)
    return (
        in_frame,
        np.where(in_frame, su - 0.5, zero),
        np.where(in_frame, sv - 0.5, zero),
        np.where(in_frame, q[2], zero),
    )


def _sample(image, source, su, sv, source_depth, wanted, in_frame, tolerance):
    """Bilinear samples (H, W, 3) uint8 of ``image`` at ``(su, sv)`` over the neighbours that see the point.

    A neighbour sees it when it shows object ``wanted`` at a z-depth within ``tolerance`` of
    ``source_depth``; ``visible`` (H, W) is where the nearest neighbour does (and ``in_frame``).
    """
    source_height, source_width = np.asarray(source.depth).shape
    x0, y0 = np.floor(su), np.floor(sv)
    fx, fy = su - x0, sv - y0
    x0, y0 = x0.astype(np.intp), y0.astype(np.intp)
    xs = (np.clip(x0, 0, source_width - 1), np.clip(x0 + 1, 0, source_width - 1))
    ys = (np.clip(y0, 0, source_height - 1) * source_width, np.clip(y0 + 1, 0, source_height - 1) * source_width)
    source_instances = np.asarray(source.instances).ravel()
    source_z = np.asarray(source.depth, np.float32).ravel()
    planes = image.reshape(-1, 3).T.astype(np.float32)  # (3, Hs * Ws): one gather per channel plane
    slack = np.float32(tolerance) * source_depth
    total = np.zeros_like(su)
    colour = np.zeros((3, *su.shape), np.float32)
    nearest = np.zeros(su.shape, bool)
    right, down = fx >= 0.5, fy >= 0.5
    for dy, wy, near_y in ((0, 1 - fy, ~down), (1, fy, down)):
        for dx, wx, near_x in ((0, 1 - fx, ~right), (1, fx, right)):
            index = ys[dy] + xs[dx]
            agree = (source_instances[index] == wanted) & (np.abs(source_z[index] - source_depth) <= slack)
            weight = np.where(agree, wx * wy, np.float32(0))
            total += weight
            colour += weight * np.take(planes, index, axis=1)
            nearest |= agree & near_y & near_x
    visible = in_frame & nearest
    with np.errstate(invalid="ignore", divide="ignore"):
        colour = np.rint(colour / total).clip(0, 255)
    colour = np.where(visible, colour, np.float32(0)).astype(np.uint8)
    return np.ascontiguousarray(colour.transpose(1, 2, 0)), visible


# -- carried layers: what an edit step or a view pastes, as a file --------------------------------
def carried_layer(carried: Carried, region: np.ndarray | None = None) -> np.ndarray:
    """The pixels to paste as an RGBA image: the carried colours, alpha 255 where carried (inside ``region``).

    Parameters
    ----------
    carried : Carried
    region : (H, W) bool, optional
        Keep only the carried pixels inside it (an edit step pastes only where its edits changed the view).

    Returns
    -------
    (H, W, 4) uint8
        RGB 0 where alpha is 0, so the layer's pixels (and :func:`layer_sha256`) depend on what was carried only.
    """
    where = carried.mask if region is None else carried.mask & np.asarray(region, dtype=bool)
    rgb = np.where(where[..., None], carried.image, np.uint8(0))
    return np.dstack([rgb, np.where(where, np.uint8(255), np.uint8(0))])


def layer_sha256(layer: np.ndarray | Image.Image) -> str:
    """SHA-256 of a carried layer's RGBA pixels and shape (independent of PNG compression)."""
    import hashlib

    array = np.asarray(layer)
    if array.ndim != 3 or array.shape[2] != 4:
        array = np.asarray(layer.convert("RGBA"))  # type: ignore[union-attr]  # only a PIL image is not RGBA
    return hashlib.sha256(f"{array.shape}".encode() + array.tobytes()).hexdigest()


def check_strength(strength: object, steps: int, parameter: str = "carry_strength") -> float:
    """``strength`` as a float in [0, 1] that, when above 0, leaves at least one of ``steps`` denoising steps.

    Raises
    ------
    Sq2imgError
        Naming ``parameter``.
    """
    value = check_number(strength, parameter, 0.0, 1.0)
    if value > 0 and int(int(steps) * value) < 1:
        raise Sq2imgError(
            f"{parameter} {value:g} of {steps} steps re-noises the carried pixels by no denoising step"
            " (steps x strength < 1); use 0 to paste them exactly, or raise it or the steps"
        )
    return value


# -- the record: what a carried image was made from, and reproducing it ---------------------------
def carry_record(
    sources: Sequence[Sequence[str]],
    sources_sha256: Sequence[Sequence[str]],
    layers: Sequence[np.ndarray],
    layer_names: Sequence[str],
    strength: float,
) -> dict[str, Any]:
    """The ``carry`` entry of a carried image's metadata (lists by ``options.image_index``).

    Parameters
    ----------
    sources, sources_sha256 : list of list of str
        Per image, the file names of the images it carried from and their pixel hashes
        (:func:`sq2img.metadata.image_sha256`).
    layers : list of (H, W, 4) uint8
        Per image, its carried layer (:func:`carried_layer`).
    layer_names : list of str
        Per image, the layer's file name.
    strength : float
        The carry strength.

    Returns
    -------
    dict
        ``sources``, ``sources_sha256``, ``layers``, ``layers_sha256``, ``strength`` and
        ``carried_fraction`` (share of the image's pixels carried, the same for every image).
    """
    return {
        "sources": [list(names) for names in sources],
        "sources_sha256": [list(hashes) for hashes in sources_sha256],
        "layers": list(layer_names),
        "layers_sha256": [layer_sha256(layer) for layer in layers],
        "strength": float(strength),
        "carried_fraction": float((np.asarray(layers[0])[..., 3] > 0).mean()),
    }


def recorded_layer(record: ImageRecord, image_path: Path) -> tuple[np.ndarray, list[Path]] | None:
    """The carried layer a carried image was made from, read beside it: ``(layer (H, W, 4) uint8, files)``.

    None for an image whose record has no ``carry``. The image's sources (the images it carried
    from) must be beside it too, with their recorded pixels, so the whole chain reproduces;
    ``files`` are the layer's and the sources' paths.

    Raises
    ------
    Sq2imgError
        Naming the first file that is missing or changed, and what to do.
    """
    carried = record.carry
    if not carried:
        return None
    index = int(record.options.get("image_index", 0))
    what = f"{image_path}: a carried image ({100 * carried['carried_fraction']:.1f}% of its pixels carried)"
    try:
        name, digest = carried["layers"][index], carried["layers_sha256"][index]
        sources = list(zip(carried["sources"][index], carried["sources_sha256"][index], strict=True))
    except (IndexError, ValueError):
        raise Sq2imgError(f"{what} whose record lacks its layer or sources; make it again") from None
    files = []

    def beside(file_name, role):
        path = contained(image_path.parent, file_name, f"recorded {role}")
        if not path.is_file():
            raise Sq2imgError(
                f"{what}: reproducing it needs its {role} {terminal_safe(file_name)} beside it; restore it or make"
                " the image again"
            )
        files.append(path)
        return path

    for source, source_digest in sources:
        with open_image(beside(source, "carry source"), "carry source") as opened:
            if image_sha256(opened) != source_digest:
                raise Sq2imgError(
                    f"{image_path.parent / source}: pixels differ from the image {image_path.name} carried"
                )
    with open_image(beside(name, "carried layer"), "carried layer") as opened:
        layer = np.asarray(opened.convert("RGBA"))
    if layer_sha256(layer) != digest:
        raise Sq2imgError(f"{image_path.parent / name}: pixels differ from the layer {image_path.name} was made with")
    return layer, files


def carry_note(record: dict[str, Any]) -> str:
    """How ``reproduce`` describes a carried image's start (empty for other images)."""
    carried = record.get("carry") or {}
    if not carried:
        return ""
    index = int(record["options"].get("image_index", 0))
    sources = " ".join((carried.get("sources") or [[]] * (index + 1))[index]) or "nothing"
    return f"; carried: {100 * carried['carried_fraction']:.1f}% from {sources}"
