"""Condition types: a rendered view -> the image one kind of ControlNet was trained on.

Each :class:`Condition` turns a :class:`sq2img.render.RenderResult` into an (H, W, 3) uint8 RGB
image; :data:`CONDITIONS` is the registry. Adding a type is one function and one entry here.

- ``depth``: near = bright, background black, as the MiDaS/DPT maps of the depth ControlNets
  (``encoding="disparity"``, the default, or ``"linear"``; see :func:`depth_image`).
- ``normal``: camera-space normals in the convention of ``lllyasviel/control_v11p_sd15_normalbae``
  (see :func:`normal_image`).
- ``seg``: ADE20K classes in the palette of ``lllyasviel/control_v11p_sd15_seg``
  (see :mod:`sq2img.render.segmentation`; option ``seg_map``).
- ``edges``: white lines on black where objects, depth or surface orientation change, for edge
  ControlNets such as ``lllyasviel/control_v11p_sd15_canny`` (see :func:`edge_image`).

This module knows render results and nothing of diffusion.
"""

from __future__ import annotations

import difflib
import inspect
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import Sq2imgError, Sq2imgWarning
from .segmentation import legend, resolve_seg_map, seg_colors

if TYPE_CHECKING:
    import PIL.Image

    from .renderer import RenderResult

DEPTH_ENCODINGS = ("disparity", "linear")
EDGE_DEPTH_STEP = 0.04  # relative depth jump between neighbours that makes an edge
EDGE_CREASE_DEGREES = 30.0  # angle between neighbouring normals that makes an edge
_LEVEL_SLACK = 1e-3


@dataclass(frozen=True)
class Condition:
    """One condition type.

    Attributes
    ----------
    name : str
        Registry key, e.g. ``"seg"``.
    description : str
        One line for help texts.
    make : callable
        ``make(result, **options) -> (H, W, 3) uint8``.
    suffix : str
        File name suffix of its image (``<stem>_<suffix>.png``).
    legend : callable or None
        ``legend(result, **options) -> dict``, written as ``<stem>_<suffix>.json`` beside the image.
    """

    name: str
    description: str
    make: Callable
    suffix: str = ""
    legend: Callable | None = None

    @property
    def options(self) -> tuple[str, ...]:
        """Names of the keyword options ``make`` accepts."""
        parameters = list(inspect.signature(self.make).parameters.values())[1:]
        return tuple(p.name for p in parameters if p.kind is p.KEYWORD_ONLY or p.kind is p.POSITIONAL_OR_KEYWORD)

    @property
    def file_suffix(self) -> str:
        return self.suffix or self.name


# -- depth ---------------------------------------------------------------------------------------
def valid_depth(depth: ArrayLike) -> np.ndarray:
    """Mask (H, W) of pixels that hit something (finite depth > 0)."""
    depth = np.asarray(depth)
    return np.isfinite(depth) & (depth > 0)


def depth_image(depth: ArrayLike, encoding: str = "disparity") -> np.ndarray:
    """ControlNet depth conditioning image.

    Parameters
    ----------
    depth : (H, W) array_like
        Metric depth, 0 (or non-finite) where nothing is hit.
    encoding : {"disparity", "linear"}
        ``disparity``: 1/depth normalised to [0, 1] over the valid pixels (what MiDaS/DPT give the
        public depth ControlNets); ``linear``: 1 - normalised depth, which keeps far walls and
        floors distinguishable in deep rooms. Either way the nearest pixel is 255 and the farthest 0.

    Returns
    -------
    (H, W, 3) uint8
        Grey RGB, non-increasing in depth; 0 for the background.
    """
    if encoding not in DEPTH_ENCODINGS:
        raise Sq2imgError(f"unknown depth encoding {encoding!r}; use one of {', '.join(DEPTH_ENCODINGS)}")
    depth = np.asarray(depth, dtype=np.float64)
    valid = valid_depth(depth)
    level = np.zeros(depth.shape)
    if valid.any():
        values = 1.0 / depth[valid] if encoding == "disparity" else -depth[valid]
        low, high = values.min(), values.max()
        level[valid] = (values - low) / (high - low) if high > low else 1.0
    grey = np.round(level * 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=-1)


def _depth(result, encoding="disparity"):
    return depth_image(result.depth, encoding)


# -- normal --------------------------------------------------------------------------------------
def normal_image(normals: ArrayLike) -> np.ndarray:
    """Normal map in the NormalBae convention of ``control_v11p_sd15_normalbae``.

    The ControlNet 1.1 normal model reads normals as its annotator (Bae et al., ScanNet protocol)
    draws them: "blue is front, red is left, green is top", each component mapped by
    ``uint8(255 * clip((n + 1) / 2, 0, 1))``. From OpenCV camera axes (x right, y down, z forward)
    that is ``(-x, -y, -z)``: a surface facing the camera is (127, 127, 255), one facing left
    (255, 127, 127), one facing up (127, 255, 127).

    Parameters
    ----------
    normals : (H, W, 3) array_like
        Unit normals in OpenCV camera axes; all-zero where nothing is hit.

    Returns
    -------
    (H, W, 3) uint8
        Background (zero normals) is black (0, 0, 0), which the ScanNet/NYU loaders of the
        annotator's training data treat as "no normal".
    """
    normals = np.asarray(normals, dtype=np.float64)
    flipped = -normals  # (left, up, towards the camera)
    # truncation as in the annotator; the 1e-3 of a level absorbs float32 rounding (1 - 6e-8 stays 255)
    rgb = (np.clip((flipped + 1.0) * 0.5, 0.0, 1.0) * 255.0 + _LEVEL_SLACK).astype(np.uint8)
    rgb[~np.any(normals != 0, axis=-1)] = 0
    return rgb


def _normals_of(result, name):
    if result.normals is None:
        raise Sq2imgError(f"condition {name!r} needs the render's normals; render with normals=True")
    return result.normals


def _normal(result):
    return normal_image(_normals_of(result, "normal"))


# -- seg -----------------------------------------------------------------------------------------
def _seg(result, seg_map=None):

    table = resolve_seg_map(seg_map)
    image, unknown = seg_colors(result.instances, result.instance_ids, table)
    if unknown:
        names = ", ".join(repr(label) for label in unknown)
        warnings.warn(
            Sq2imgWarning(
                f"no ADE20K class for label{'s' if len(unknown) > 1 else ''} {names}; drawn as {table.fallback!r}"
                " (map them in a seg map file: docs/rendering.md)"
            ),
            stacklevel=3,
        )
    return image


def _seg_legend(result, seg_map=None):

    return legend(result.instances, result.instance_ids, resolve_seg_map(seg_map))


# -- edges ---------------------------------------------------------------------------------------
def edge_image(depth: ArrayLike, instances: ArrayLike, normals: ArrayLike | None) -> np.ndarray:
    """White (255) one-pixel lines on black where neighbouring pixels differ in object, depth or orientation.

    A pixel is on an edge when its right or lower neighbour belongs to another object (or the
    background), lies more than ``EDGE_DEPTH_STEP`` (relative) nearer or farther, or faces more
    than ``EDGE_CREASE_DEGREES`` away: occluding contours and the creases of box-like primitives,
    what an edge detector finds in a photo of the scene.

    Returns
    -------
    (H, W, 3) uint8
    """
    depth = np.asarray(depth, dtype=np.float64)
    instances = np.asarray(instances)
    normals = np.asarray(normals, dtype=np.float64)
    cos_crease = np.cos(np.radians(EDGE_CREASE_DEGREES))
    edge = np.zeros(depth.shape, dtype=bool)
    for axis in (0, 1):
        a = tuple(slice(None, -1) if i == axis else slice(None) for i in range(2))
        b = tuple(slice(1, None) if i == axis else slice(None) for i in range(2))
        hit = valid_depth(depth[a]) & valid_depth(depth[b])
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.abs(depth[a] - depth[b]) / np.minimum(depth[a], depth[b])
        crease = (normals[a] * normals[b]).sum(-1) < cos_crease
        differs = (instances[a] != instances[b]) | (hit & ((step > EDGE_DEPTH_STEP) | crease))
        edge[a] |= differs
    grey = np.where(edge, 255, 0).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=-1)


def _edges(result):
    return edge_image(result.depth, result.instances, _normals_of(result, "edges"))


# -- registry ------------------------------------------------------------------------------------
CONDITIONS = {
    c.name: c
    for c in (
        Condition("depth", "depth map, near bright (MiDaS-style disparity or linear)", _depth, suffix="control"),
        Condition("normal", "camera-space normal map, NormalBae colours (blue front, red left, green up)", _normal),
        Condition("seg", "ADE20K-150 segmentation from the objects' labels", _seg, legend=_seg_legend),
        Condition("edges", "object, depth and crease edges, white on black", _edges),
    )
}


def get_condition(name: str) -> Condition:
    """The registered :class:`Condition` called ``name``; :class:`Sq2imgError` with a suggestion otherwise."""
    if name in CONDITIONS:
        return CONDITIONS[name]
    close = difflib.get_close_matches(str(name), list(CONDITIONS), n=1, cutoff=0.5)
    hint = f"did you mean {close[0]!r}?" if close else f"conditions: {', '.join(CONDITIONS)}"
    raise Sq2imgError(f"unknown condition {name!r} ({hint})")


def _check_options(condition, options):
    unknown = sorted(set(options) - set(condition.options))
    if unknown:
        accepted = ", ".join(condition.options) or "none"
        raise Sq2imgError(f"condition {condition.name!r} takes no option {unknown[0]!r} (options: {accepted})")


def condition_array(result: RenderResult, name: str, **options: Any) -> np.ndarray:
    """The (H, W, 3) uint8 image of condition ``name`` for ``result`` (see :data:`CONDITIONS`)."""
    condition = get_condition(name)
    _check_options(condition, options)
    return condition.make(result, **options)


def condition_image(result: RenderResult, name: str, **options: Any) -> PIL.Image.Image:
    """The image of condition ``name`` for a render result, as an RGB ``PIL.Image``.

    Parameters
    ----------
    result : RenderResult
    name : str
        A key of :data:`CONDITIONS`.
    **options
        Those the condition takes (:attr:`Condition.options`), e.g. ``encoding="linear"`` for
        ``depth``, ``seg_map=PATH`` for ``seg``.
    """
    from PIL import Image

    return Image.fromarray(condition_array(result, name, **options))  # (H, W, 3) uint8: RGB


def condition_legend(result: RenderResult, name: str, **options: Any) -> dict[str, Any] | None:
    """The legend document of condition ``name`` (``seg``'s classes), or None for a type without one."""
    condition = get_condition(name)
    _check_options(condition, options)
    return None if condition.legend is None else condition.legend(result, **options)
