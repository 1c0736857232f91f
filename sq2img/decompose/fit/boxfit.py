"""The one-box hypothesis: an object whose points lie on one box (or one flat slab) within the noise.

Walls, floors, rugs, paintings, table tops and cabinets are one box. Left to the multi-start
search, such an object can come back as several rounded tiles with gaps between them, which a
depth image shows as holes and seams. :func:`one_box_fits` tests each object first: a box on the
points' principal axes (turned to the smallest volume), spanning their robust extent, is kept
when almost every point lies within a tolerance of its surface (accuracy) and almost all of its
surface lies within the tolerance of some point (completeness, leaving out one face, which a scan
of an object on the floor does not see).
"""

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch

# A box as (scale (3,), rotation (3, 3), translation (3,)): half extents, axes as columns, centre.
Box = tuple[np.ndarray, np.ndarray, np.ndarray]

BOX_EXPONENT = 0.1


def _axis_rotations(axes, angle):
    """Rotations (B, 3, 3) by ``angle`` about each unit axis of ``axes`` (B, 3) (Rodrigues)."""
    c, s = np.cos(angle), np.sin(angle)
    zero = np.zeros(len(axes))
    x, y, z = axes.T
    k = np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], 1)
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def _extent(points, frames, low, high):
    """``low``- and ``high``-percentiles (linear interpolation, as ``np.percentile``) of each cloud of
    ``points`` (B, N, 3) along the columns of its frame (B, 3, 3): (B, 3) each. One partial sort
    for both, as the rotation search makes thousands."""
    local = np.swapaxes(frames, -1, -2) @ np.swapaxes(points, -1, -2)  # (B, 3, N): each axis contiguous
    n = local.shape[-1]
    where = np.array([low, high]) / 100.0 * (n - 1)
    below = np.floor(where).astype(int)
    above = np.minimum(below + 1, n - 1)
    ranked = np.partition(local, np.unique(np.r_[below, above]), axis=-1)
    frac = where - below
    bounds = ranked[..., below] * (1 - frac) + ranked[..., above] * frac  # (B, 3, 2)
    return bounds[..., 0], bounds[..., 1]


def principal_boxes(
    points: np.ndarray, low: float = 0.5, high: float = 99.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`principal_box` of every cloud of ``points`` (B, N, 3), searched for all at once.

    Every cloud makes the same sequence of trial turns, each from its own frame kept so far, so
    the search is the one-by-one search of each cloud, in one array operation per turn (it was
    most of a 50-object decomposition's one-box tests).

    Returns
    -------
    frames : (B, 3, 3) ndarray
    lo, hi : (B, 3) ndarray
    """
    points = np.asarray(points, dtype=np.float64)
    centred = points - points.mean(1, keepdims=True)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    frames = np.swapaxes(vt, -1, -2).copy()
    frames[np.linalg.det(frames) < 0, :, 2] *= -1

    def volume(f):
        lo, hi = _extent(points, f, low, high)
        return np.prod(np.maximum(hi - lo, 1e-6), axis=-1)

    best = volume(frames)
    coarse = np.radians(np.arange(5, 90, 5))
    fine = np.radians(np.r_[-4:0, 1:5])
    for angles in (coarse, fine, fine):
        for k in range(3):
            for angle in angles:
                trials = _axis_rotations(frames[:, :, k], angle) @ frames
                volumes = volume(trials)
                shrinks = volumes < best * 0.999
                best = np.where(shrinks, volumes, best)
                frames = np.where(shrinks[:, None, None], trials, frames)
    lo, hi = _extent(points, frames, low, high)
    return frames, lo, hi


def principal_box(
    points: np.ndarray, low: float = 0.5, high: float = 99.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A box around ``points`` (N, 3): the principal axes turned to the smallest robust volume.

    The axes are turned about each of themselves in 5 degree steps over a quarter turn, then in
    1 degree steps within 5 degrees, keeping every turn that shrinks the box.

    Returns
    -------
    frame : (3, 3) ndarray
        Columns are the box axes (a proper rotation).
    lo, hi : (3,) ndarray
        ``low``- and ``high``-percentile coordinates of the points along the axes.
    """
    frames, lo, hi = principal_boxes(np.asarray(points, dtype=np.float64)[None], low, high)
    return frames[0], lo[0], hi[0]


def box_surface_distance(local: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Unsigned distance (N,) of box-frame points (N, 3) to the surface of the box ``|x| <= half``."""
    q = np.abs(local) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = -np.max(q, axis=1)
    return np.where((q <= 0).all(1), inside, outside)


def box_surface_samples(half: np.ndarray, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform samples (count, 3) of the surface of the box ``|x| <= half`` (box frame) and their faces (count,).

    Faces are numbered ``2 k`` (at ``-half[k]``) and ``2 k + 1`` (at ``+half[k]``)."""
    areas = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]]).repeat(2)
    face = rng.choice(6, size=count, p=areas / areas.sum())
    samples = rng.uniform(-1.0, 1.0, size=(count, 3)) * half
    axis = face // 2
    samples[np.arange(count), axis] = np.where(face % 2 == 0, -1.0, 1.0) * half[axis]
    return samples, face


def one_box(
    points: np.ndarray,
    tolerance: float,
    max_outliers: float = 0.02,
    max_unseen: float = 0.1,
    min_half: float | None = None,
    seed: int = 0,
    box: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> Box | None:
    """The box of ``points`` when it fits them, else None.

    Parameters
    ----------
    points : (N, 3) ndarray
        Normalised points (object radius 0.5).
    tolerance : float
        Distance within which a point is on the box and a box sample is seen (normalised units).
    max_outliers : float
        Largest share of points farther than ``tolerance`` from the box surface.
    max_unseen : float
        Largest share of the box's area farther than twice ``tolerance`` from every point, leaving out
        the face least seen (one that rests on the floor or against a wall is not scanned).
    min_half : float, optional
        Thinnest half extent (default a quarter of ``tolerance``): a slab seen from one side.
    seed : int
    box : (frame, lo, hi), optional
        The points' :func:`principal_box`, when already computed.

    Returns
    -------
    (scale (3,), rotation (3, 3), translation (3,)) or None
    """
    from scipy.spatial import cKDTree

    if not np.isfinite(tolerance) or len(np.unique(points, axis=0)) < 4:
        return None
    frame, lo, hi = principal_box(points) if box is None else box
    half = np.maximum(0.5 * (hi - lo), 0.25 * tolerance if min_half is None else min_half)
    centre = frame @ (0.5 * (lo + hi))
    local = (points - centre) @ frame
    if np.mean(box_surface_distance(local, half) > tolerance) > max_outliers:
        return None
    samples, face = box_surface_samples(half, 2048, np.random.default_rng(seed))
    gap, _ = cKDTree(local).query(samples)
    far = gap > 2.0 * tolerance  # twice: random points leave gaps of about the tolerance anyway
    unseen = np.bincount(face, weights=far, minlength=6) / np.maximum(np.bincount(face, minlength=6), 1)
    if np.mean(far[face != int(np.argmax(unseen))]) > max_unseen:
        return None
    return half, frame, centre


def one_box_fits(
    batch: "torch.Tensor | np.ndarray", tolerance: "Sequence[float] | torch.Tensor", **options: Any
) -> list[Box | None]:
    """:func:`one_box` of every object of a normalised batch.

    Parameters
    ----------
    batch : (B, N, 3) torch.Tensor or ndarray
    tolerance : (B,) sequence of float
    **options
        As for :func:`one_box`.

    Returns
    -------
    list of (scale, rotation, translation) or None
    """
    points = np.asarray(batch, dtype=np.float64)
    boxes = zip(*principal_boxes(points), strict=True)
    return [one_box(p, float(t), box=box, **options) for p, t, box in zip(points, tolerance, boxes, strict=True)]
