"""Region-locked regeneration of edit steps: redraw only the pixels an edit changed, keep the rest bit for bit.

Two renders of an edit step (before and after, same camera) give the change region: pixels whose
object or depth differs, plus the full old and new silhouettes of the edited objects, dilated by a
margin (:func:`change_region`). :func:`regenerate` has the generator redraw that region of the
previous images with ControlNet inpainting (same seed, new control image), then blends the result
into them with feathered weights (:func:`feather`, :func:`composite`) that are exactly 0 outside
the region, so every pixel there is the previous image's.

>>> region = change_region(before, after, margin_px=16, objects=["plant"])
>>> (image,) = regenerate(generator, [previous], control, region, "a living room", seed=5)
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import Sq2imgError
from ..generation import Inpainting
from ..io import contained
from ..limits import MAX_LOCK_MARGIN, check_number
from ..metadata import METADATA_KEY, attach_metadata, image_sha256, open_image
from ..text import terminal_safe

if TYPE_CHECKING:
    from PIL import Image

    from ..camera import Camera
    from ..generation import Generator, SamplingOptions
    from ..limits import Names
    from ..record import ImageRecord
    from ..render import RenderResult
    from ..scene import Scene
    from .script import Step

DEFAULT_MARGIN = 0.03
"""Margin of ``sq2img edit --lock`` as a fraction of the image's shorter side: 15.4 px at 512, 3.8 at 128."""
DEFAULT_MARGIN_PX = 16  # pixel-level default of change_region and regenerate (a 512-pixel image's margin)
DEFAULT_DEPTH_TOLERANCE = 1e-3  # metres; renders of unchanged geometry agree far better than this


# -- regions ------------------------------------------------------------------------------------
def check_margin(margin: object, parameter: str = "lock_margin", names: Names = None) -> float:
    """``margin`` as a float fraction in [0, :data:`sq2img.limits.MAX_LOCK_MARGIN`], else one line saying so."""
    try:
        return check_number(margin, parameter, 0, MAX_LOCK_MARGIN, names)
    except Sq2imgError as exc:
        raise Sq2imgError(
            f"{exc}: the margin is a fraction of the image's shorter side (default {DEFAULT_MARGIN:g}, 15 px at 512)"
        ) from None


def margin_pixels(margin: float, width: int, height: int) -> float:
    """A lock margin given as a fraction of the image's shorter side, in pixels of a ``width`` x ``height`` image."""
    return float(margin) * min(int(width), int(height))


def _object_codes(result, names):
    """(H, W) int32: per pixel, 1 + the index of its object id in ``names``; 0 for the background."""
    lookup = np.zeros(len(result.instance_ids) + 1, dtype=np.int32)
    for index, entry in enumerate(result.instance_ids, start=1):
        lookup[index] = names.index(entry["id"]) + 1
    return lookup[result.instances]


def dilate(region: np.ndarray, radius_px: float) -> np.ndarray:
    """``region`` (H, W) bool grown by a disc of ``radius_px`` pixels (Euclidean)."""
    from scipy.ndimage import distance_transform_edt

    region = np.asarray(region, dtype=bool)
    if radius_px <= 0 or not region.any():
        return region.copy()
    return distance_transform_edt(~region) <= radius_px


def change_region(
    before: RenderResult,
    after: RenderResult,
    margin_px: float = DEFAULT_MARGIN_PX,
    depth_tolerance: float = DEFAULT_DEPTH_TOLERANCE,
    objects: Iterable[str] = (),
) -> np.ndarray:
    """The pixels an edit changed, dilated by a margin.

    Instance masks are compared by object id, so deleting or adding an object (which renumbers the
    instance indices) does not mark the untouched objects as changed.

    Parameters
    ----------
    before, after : sq2img.render.RenderResult
        Renders of the previous and the current scene from the same camera (same size).
    margin_px : float
        Dilation radius in pixels (covers soft edges, halos and contact shadows around the objects).
    depth_tolerance : float
        Depth differences up to this many metres count as unchanged.
    objects : iterable of str
        Ids of the edited objects: their silhouettes in both renders are included in full, so an
        object moved by less than its own size is redrawn where it overlaps its old place too.

    Returns
    -------
    (H, W) bool
        True where the image must be regenerated.
    """
    if before.depth.shape != after.depth.shape:
        raise ValueError(f"renders differ in size: {before.depth.shape} and {after.depth.shape}")
    names = sorted({entry["id"] for entry in (*before.instance_ids, *after.instance_ids)})
    old, new = _object_codes(before, names), _object_codes(after, names)
    changed = (old != new) | (np.abs(before.depth.astype(np.float64) - after.depth) > depth_tolerance)
    edited = [names.index(name) + 1 for name in objects if name in names]
    if edited:
        changed |= np.isin(old, edited) | np.isin(new, edited)
    return dilate(changed, margin_px)


def edited_objects(before: Scene, after: Scene) -> list[str]:
    """Ids of objects added, deleted or changed between two scenes (``Scene``), sorted."""
    old = {obj.id: obj for obj in before.objects}
    new = {obj.id: obj for obj in after.objects}
    return sorted(name for name in old.keys() | new.keys() if old.get(name) != new.get(name))


def feather(region: np.ndarray, width_px: float) -> np.ndarray:
    """Blend weights that ramp from the region's edge inwards.

    Parameters
    ----------
    region : (H, W) bool
    width_px : float
        Pixels over which the weight rises to 1; 0 gives a hard edge.

    Returns
    -------
    (H, W) float32
        In [0, 1]: exactly 0 outside ``region``, ``min(1, d / width_px)`` inside, where ``d`` is the
        distance in pixels to the nearest pixel outside (the image border is not an edge).
    """
    from scipy.ndimage import distance_transform_edt

    region = np.asarray(region, dtype=bool)
    if width_px <= 0 or region.all() or not region.any():
        return region.astype(np.float32)
    distance = distance_transform_edt(region)
    return np.clip(distance / width_px, 0.0, 1.0).astype(np.float32)


def composite(
    previous: np.ndarray | Image.Image, generated: np.ndarray | Image.Image, weights: np.ndarray
) -> np.ndarray:
    """Blend ``generated`` into ``previous``: ``previous * (1 - w) + generated * w``, rounded.

    Parameters
    ----------
    previous, generated : (H, W, 3) uint8 arrays or PIL images
    weights : (H, W) float in [0, 1]

    Returns
    -------
    (H, W, 3) uint8
        Where ``weights`` is 0 the pixels are ``previous``'s, bit for bit.
    """
    previous, generated = np.asarray(previous), np.asarray(generated)
    weights = np.asarray(weights, dtype=np.float32)
    if previous.shape != generated.shape or previous.shape[:2] != weights.shape:
        raise ValueError(f"composite shapes differ: {previous.shape}, {generated.shape}, weights {weights.shape}")
    if previous.dtype != np.uint8 or generated.dtype != np.uint8:
        raise ValueError(f"composite needs uint8 images, got {previous.dtype} and {generated.dtype}")
    alpha = weights[..., None]
    blended = np.round(previous * (1.0 - alpha) + generated * alpha).clip(0, 255).astype(np.uint8)
    return np.where(alpha > 0, blended, previous)


def mask_image(weights: np.ndarray) -> np.ndarray:
    """(H, W) uint8 of blend weights, rounded up: 0 exactly where the previous pixels are kept."""
    return np.ceil(np.asarray(weights, dtype=np.float64) * 255).clip(0, 255).astype(np.uint8)


def blend_weights(region: np.ndarray, feather_px: float, layer: np.ndarray | Image.Image | None = None) -> np.ndarray:
    """A locked step's blend weights: :func:`feather` of ``region``, 0 where a carried ``layer`` (RGBA) keeps pixels."""
    weights = feather(region, feather_px)
    return weights if layer is None else np.where(np.asarray(layer)[..., 3] > 0, np.float32(0), weights)


def mask_picture(region: np.ndarray, feather_px: float, layer: np.ndarray | Image.Image | None = None) -> Image.Image:
    """A locked step's mask file picture (PIL "L"): its blend weights (:func:`blend_weights`), nonzero exactly
    on the pixels drawn."""
    from PIL import Image

    return Image.fromarray(mask_image(blend_weights(region, feather_px, layer)))


# -- when a step may be locked ------------------------------------------------------------------
def full_regeneration_reason(
    previous: Step | None, step: Step, previous_camera: Camera | None = None, camera: Camera | None = None
) -> str | None:
    """Why ``step`` must be regenerated in full, or None when it can be region-locked.

    Parameters
    ----------
    previous : sq2img.edit.Step or None
        The previous rendered step (None for the first one).
    step : sq2img.edit.Step
    previous_camera, camera : Camera, optional
        The views the two steps were rendered from.

    Returns
    -------
    str or None
        ``"lock off"``, ``"first step"``, ``"camera changed"``, ``"prompt changed"``,
        ``"negative prompt changed"``, ``"style changed"`` or ``"seed changed"``.

    Notes
    -----
    Every non-geometric command (camera, prompt, negative, style, seed) shows in these settings, so
    when they are equal the changes since the previous render are geometric only.
    """
    if not (step.lock or step.carry):
        return "lock off"
    if previous is None:
        return "first step"
    if previous.camera != step.camera or previous_camera != camera:
        return "camera changed"
    if previous.prompt != step.prompt:
        return "prompt changed"
    if (previous.negative or "") != (step.negative or ""):
        return "negative prompt changed"
    if (previous.style, previous.style_preset) != (step.style, step.style_preset):
        return "style changed"
    if previous.seed != step.seed:
        return "seed changed"
    return None


def describe(step: Step, record: dict[str, Any]) -> str:
    """The line the CLI prints for a step, e.g. ``step 3 'moved': locked, 4.2% of pixels regenerated``.

    ``record`` is the step's lock record: ``mode`` (locked, unchanged or full), ``reason`` (of a
    full regeneration) and ``regenerated_fraction``.
    """
    head = f"step {step.index} {step.name!r}"
    if record["mode"] == "locked" and "carried_fraction" in record:
        return (
            f"{head}: carried {100 * record['carried_fraction']:.1f}% of pixels from the previous image,"
            f" {100 * record['regenerated_fraction']:.1f}% regenerated"
        )
    if record["mode"] == "locked":
        return f"{head}: locked, {100 * record['regenerated_fraction']:.1f}% of pixels regenerated"
    if record["mode"] == "unchanged":
        return f"{head}: unchanged, previous image reused (no pixel changed)"
    return f"{head}: full regeneration ({record['reason']})"


# -- reproducing a locked step ------------------------------------------------------------------
def locked_start(
    record: ImageRecord, image_path: Path
) -> tuple[str, Image.Image, np.ndarray | None, list[Path]] | None:
    """What reproducing a region-locked image starts from: ``(mode, previous image, region or None, files)``.

    ``mode`` is the record's (``locked``: redraw ``region`` over the previous image; ``unchanged``:
    the previous image's pixels as they are); None for an image that was not region-locked. The
    previous image and the mask are read beside ``image_path`` under their recorded names, and
    their pixels checked against the recorded hashes; ``files`` are their paths.

    Raises
    ------
    Sq2imgError
        When one of them is missing or changed, saying the image was region-locked and what it needs.
    """
    lock = record.region_lock
    mode = lock.get("mode")
    if mode not in ("locked", "unchanged"):
        return None
    index = int(record.options.get("image_index", 0))
    names, hashes = lock.get("previous_images") or [], lock.get("previous_sha256") or []
    step = f"{image_path}: a region-locked edit step ({mode}, {100 * lock.get('regenerated_fraction', 0):.1f}% redrawn)"
    mask_recorded = bool(lock.get("mask") and lock.get("mask_sha256"))
    if index >= min(len(names), len(hashes)) or (mode == "locked" and not mask_recorded):
        raise Sq2imgError(f"{step} whose record lacks its previous image or mask; rerun the edit script to redo it")

    files = []

    def beside(name, digest, what):
        path = contained(image_path.parent, name, f"recorded {what}")
        files.append(path)
        if not path.is_file():
            raise Sq2imgError(
                f"{step}: reproducing it needs its {what} {terminal_safe(name)} beside it; restore it, or rerun"
                " the edit script"
            )
        with open_image(path, what) as opened:
            picture = opened.convert("RGB" if what == "previous image" else "L")
        if image_sha256(picture) != digest:
            raise Sq2imgError(f"{path}: pixels differ from the {what} {image_path.name} was locked on; restore it")
        return picture

    previous = beside(names[index], hashes[index], "previous image")
    region = np.asarray(beside(lock["mask"], lock["mask_sha256"], "mask")) > 0 if mode == "locked" else None
    return mode, previous, region, files


def lock_note(record: dict[str, Any]) -> str:
    """How ``reproduce`` describes a region-locked image's start (empty for other images)."""
    lock = (record.get("edit") or {}).get("region_lock") or {}
    index = int(record["options"].get("image_index", 0))
    previous = (lock.get("previous_images") or [None] * (index + 1))[index]
    if lock.get("mode") == "locked":
        return f"; region-locked: {100 * lock['regenerated_fraction']:.1f}% redrawn over {previous}"
    if lock.get("mode") == "unchanged":
        return f"; region-locked step that changed nothing: the pixels of {previous}"
    return ""


# -- regenerating a region -----------------------------------------------------------------------
def regenerate(
    generator: Generator,
    previous_images: Sequence,
    control_image: object,
    region: np.ndarray,
    prompt: str | SamplingOptions | None,
    negative_prompt: str = "",
    *,
    units: tuple | None = None,
    feather_px: float = DEFAULT_MARGIN_PX,
    extra_metadata: dict | None = None,
    regions: object = None,
    layers: list | None = None,
    carry_strength: float = 0.0,
    progress: object = None,
    **keywords: object,
) -> list[Image.Image]:
    """Redraw ``region`` of each previous image; pixels outside it stay exactly as they were.

    With carried ``layers`` (:func:`sq2img.edit.carry.carried_layer`) the region's carried pixels
    are pasted over the previous images first and kept: only the rest of the region is drawn, and
    at ``carry_strength`` > 0 a second inpainting pass re-noises the carried pixels that much.

    Parameters
    ----------
    generator : sq2img.generation.Generator
        Draws the region with its inpainting pipeline (:class:`~sq2img.generation.Inpainting`).
    previous_images : list of PIL.Image
        Image ``i`` was generated with seed ``seed + i``; all of the region's size.
    control_image : PIL.Image, path or (H, W, 3) uint8 array
        The new control image.
    region : (H, W) bool
        Pixels to regenerate (from :func:`change_region`).
    prompt : SamplingOptions or str
        The previous images' request (same seed, so the region is drawn from the same noise), or
        its prompt with ``negative_prompt`` and the keywords of
        :meth:`~sq2img.generation.Generator.generate` (``seed``, ``steps``, ...); its number of
        images is ``len(previous_images)``, its size the region's, and it has no init image.
    units : tuple of ControlUnit, optional
    feather_px : float
        Width of the blend at the region's edge, inside it (see :func:`feather`).
    extra_metadata : dict, optional
    regions : RegionalPrompts, optional
    layers : list of (H, W, 4) uint8, optional
        Per previous image, the carried pixels (RGB) and where they are (alpha 255), the same
        place in every layer; alpha outside ``region`` is ignored.
    carry_strength : float
        In [0, 1]: 0 keeps the carried pixels exactly; more redraws them with the inpainting
        pipeline at that strength (img2img inside the carried pixels, over the first pass's image).
    progress : tqdm, optional
        As for :meth:`~sq2img.generation.Generator.generate`.

    Returns
    -------
    list of PIL.Image
        With metadata; the record's ``model.pipeline`` names the inpainting pipeline.
    """
    from PIL import Image

    region = np.asarray(region, dtype=bool)
    previous_images = tuple(image.convert("RGB") for image in previous_images)
    height, width = region.shape
    sampling, units = generator.request(prompt, negative_prompt, units, **keywords)
    sampling = sampling.replace(width=width, height=height, init_image=None, strength=None)
    kept = np.zeros_like(region)
    if layers is not None:
        kept = region & (np.asarray(layers[0])[..., 3] > 0)
        previous_images = tuple(
            Image.fromarray(np.where(kept[..., None], np.asarray(layer)[..., :3], np.asarray(image)))
            for image, layer in zip(previous_images, layers, strict=True)
        )

    def inpaint(images, where, strength):
        return generator.generate(
            control_image,
            sampling.replace(num_images=len(images)),
            units=units,
            progress=progress,
            extra_metadata=extra_metadata,
            inpaint=Inpainting(images, where, strength),
            regions=regions,
        )

    drawn = inpaint(previous_images, region & ~kept, 1.0)
    weights = blend_weights(region, feather_px, layers[0] if layers is not None else None)  # carried ones stay
    blended = [composite(p, d.convert("RGB"), weights) for p, d in zip(previous_images, drawn, strict=True)]
    if carry_strength > 0 and kept.any():
        redrawn = inpaint(tuple(Image.fromarray(image) for image in blended), kept, float(carry_strength))
        blended = [composite(b, r.convert("RGB"), kept) for b, r in zip(blended, redrawn, strict=True)]
    records = [json.loads(image.info[METADATA_KEY]) for image in drawn]
    return [attach_metadata(Image.fromarray(b), r) for b, r in zip(blended, records, strict=True)]
