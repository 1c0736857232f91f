"""Flat things lying level (rugs, mats, a keyboard on a desk) as one upright box.

A scan sees a rug's top and a few points of its edges, with a centimetre of noise and tilt across
them; its bottom lies on the floor. The box-parts cut and LM refinement fit such a slab in tilted,
thick pieces whose top stands a centimetre or two above the rug's own (a bed on the rug parts it
into strips): the rug's points then lie nearer the floor than the rug. :func:`flat_box` fits the
slab directly instead: level, footprint turned to the smallest area, top at the scanned top.
"""

from collections.abc import Sequence

import numpy as np

from sq2img.decompose.fit.boxfit import BOX_EXPONENT
from sq2img.decompose.scenes.boxparts import upright_frame
from sq2img.scene import Primitive

# Largest height (1-99 % of the points along up) of a flat thing, as a share of its smaller
# footprint side (also 1-99 %): a rug 1 cm thick and 1.4 m wide is 0.01; a keyboard, 0.17, is not.
FLAT_RATIO = 0.1


def flat_box(points: np.ndarray, up: Sequence[float] | np.ndarray, flat_ratio: float = FLAT_RATIO) -> Primitive | None:
    """One level box for ``points`` (N, 3) when they lie flat along ``up`` (3,), else None.

    The footprint is turned about ``up`` to the smallest area of the points' 0.5-99.5 % extent
    (:func:`sq2img.decompose.scenes.boxparts.upright_frame`) and spans that extent; the top is at
    the median height (a scan sees a slab's top: the noise and the edges do not lift it), or of the
    upper layer where the points lie in two (a mesh's samples of its top and bottom faces), and the
    bottom at the 1st percentile.

    Parameters
    ----------
    points : (N, 3) ndarray
        Input units.
    up : (3,) sequence
        Up direction.
    flat_ratio : float
        Largest height (1-99 %) as a share of the smaller footprint side for the points to lie flat.

    Returns
    -------
    sq2img.scene.Primitive or None
    """
    if len(points) < 10:
        return None
    frame = upright_frame(points, up)
    local = points @ frame
    low, high = np.percentile(local[:, :2], [0.5, 99.5], axis=0)
    bottom, high_end = np.percentile(local[:, 2], [1, 99])
    top = _top(local[:, 2], 0.5 * (bottom + high_end))
    height = high_end - bottom
    if height > flat_ratio * float((high - low).min()) or top <= bottom:
        return None
    centre = np.r_[0.5 * (low + high), 0.5 * (bottom + top)]
    half = np.r_[0.5 * (high - low), 0.5 * (top - bottom)]
    return Primitive.from_arrays(np.maximum(half, 1e-6), (BOX_EXPONENT, BOX_EXPONENT), frame, frame @ centre)


def _top(heights, middle):
    """The median of ``heights`` (M,), or of those above ``middle`` when they form a layer of their own:
    the halves' medians further apart than 6 robust sigmas of the upper half (one noisy layer: 2.3)."""
    upper, lower = heights[heights >= middle], heights[heights < middle]
    sigma = 1.4826 * np.median(np.abs(upper - np.median(upper)))
    if len(lower) and np.median(upper) - np.median(lower) > 6.0 * sigma:
        return float(np.median(upper))
    return float(np.median(heights))


def flat_parts(points: np.ndarray, parts: np.ndarray, up: Sequence[float] | np.ndarray) -> list[Primitive] | None:
    """:func:`flat_box` of each part of ``points`` (N, 3) (``parts`` (N,) int, -1: in none), or None
    when one of them does not lie flat."""
    boxes = [flat_box(points[parts == part], up) for part in np.unique(parts[parts >= 0])]
    return None if any(box is None for box in boxes) else [box for box in boxes if box is not None]
