"""How well a fit's depth agrees with its points' depth, seen from around the object.

The Chamfer proxy scores a fit by distances in 3-D, and counts the faces no scanner sees (the
bottom of a bed, the back of a wardrobe against a wall) as much as the ones a camera in the room
sees; a pile of rounded tiles can score better than the boxes a depth image would show right.
:func:`view_disagreement` instead compares orthographic depth maps, seen from the four sides and
from above (the views a room's cameras have): the points' nearest depth per pixel against the
fit's (its surface samples' nearest), counting the pixels that one of them covers and the other
does not, or where their depths differ by more than a tolerance. No renderer: both are z-buffers
of points, pixels a few point spacings wide so that the scan's own gaps do not show.
"""

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from sq2img import superquadric
from sq2img.decompose.scenes.segment import point_spacing
from sq2img.scene import Primitive

# Surface samples per pixel area of the fit's z-buffer (dense enough to leave no sampling holes).
_SAMPLES_PER_PIXEL = 6.0
_MAX_SAMPLES = 20000


def _views(up):
    """Unit viewing directions (5, 3): four horizontal ones and straight down."""
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    seed = np.eye(3)[int(np.argmin(np.abs(up)))]
    u = np.cross(up, seed)
    u /= np.linalg.norm(u)
    v = np.cross(up, u)
    return np.stack([u, -u, v, -v, -up])


# Largest depth difference (pixels of the view check) that agrees. On the labelled scans of the 12
# tuning rooms (benchmarks/diagnose_room_choice.py, with room_views and the walls as occluders): 2
# pixels (8 point spacings, as before) gave 3.62 % wrong depth, 1 pixel 3.48 %; pixels 2 spacings wide
# (scan gaps closed) with a tolerance of 8 spacings gave 4.04 % (a living room 9.5 %).
TOLERANCE_PIXELS = 1.0

# Views of an object from the room's middle (room_views): turned this far either side of the line from
# the middle, and looking down this much (a room camera at eye height sees furniture from above).
ROOM_VIEW_TURN = np.radians(60.0)
ROOM_VIEW_TILT = np.radians(30.0)


def room_views(points: ArrayLike, middle: ArrayLike, up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Viewing directions (V, 3) that a camera inside the room has on the object ``points`` (N, 3).

    Three looking from the room's ``middle`` (3,) towards the object, turned by
    :data:`ROOM_VIEW_TURN` either side and tilted down by :data:`ROOM_VIEW_TILT`, and straight down:
    no camera looks at the back of a wardrobe against its wall. An object about the middle (its
    centre within a quarter of its footprint's diagonal of it) gets the four sides and from above.
    """
    points = np.asarray(points, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    low, high = points.min(0), points.max(0)
    away = 0.5 * (low + high) - np.asarray(middle, dtype=np.float64)
    away -= (away @ up) * up
    size = high - low
    size -= (size @ up) * up
    if np.linalg.norm(away) <= 0.25 * np.linalg.norm(size):
        return _views(up)
    ahead = away / np.linalg.norm(away)
    side = np.cross(up, ahead)
    turned = [np.cos(t) * ahead + np.sin(t) * side for t in (-ROOM_VIEW_TURN, 0.0, ROOM_VIEW_TURN)]
    tilted = [np.cos(ROOM_VIEW_TILT) * d - np.sin(ROOM_VIEW_TILT) * up for d in turned]
    return np.stack([*tilted, -up])


def fit_samples(primitives: Sequence[Primitive], pixel: float, seed: int = 0) -> np.ndarray:
    """Surface samples (M, 3) of ``primitives`` (sq2img.scene.Primitive), about ``_SAMPLES_PER_PIXEL``
    per ``pixel`` x ``pixel`` of their area (input units)."""
    samples = _primitive_samples(primitives, pixel, seed)
    return np.concatenate(samples) if samples else np.zeros((0, 3))


def _primitive_samples(primitives, pixel, seed):
    """:func:`fit_samples` of each primitive: a list of (M_j, 3) arrays."""
    rng = np.random.default_rng(seed)
    samples = []
    for prim in primitives:
        surface = superquadric.mesh(prim.scale, prim.exponents, resolution=48)  # one mesh: area and samples
        count = int(np.clip(_SAMPLES_PER_PIXEL * surface.area / pixel**2, 64, _MAX_SAMPLES))
        local = superquadric.sample_surface(prim.scale, prim.exponents, count, rng, 48, surface)
        samples.append(local @ prim.rotation_matrix.T + np.asarray(prim.translation))
    return samples


def _zbuffer(points, direction, axes, origin, pixel, shape):
    """Nearest depth along ``direction`` per pixel (``shape``), ``inf`` where no point falls."""
    cells = np.floor(((points - origin) @ axes.T) / pixel).astype(int)
    inside = (cells >= 0).all(1) & (cells[:, 0] < shape[0]) & (cells[:, 1] < shape[1])
    depth = np.full(shape, np.inf)
    np.minimum.at(depth, (cells[inside, 0], cells[inside, 1]), (points[inside] @ direction))
    return depth


class ViewCheck:
    """The five views of one object's points and of a fit's primitives, to score the fit and its subsets.

    Per view (four sides and from above), orthographic z-buffers of the points, of the
    ``occluders`` (other objects' points: where one of them lies in front of the fit, what the fit
    shows there no camera sees, so a pixel the fit covers and the points do not is not counted;
    a rug's fit under the bed standing on it) and of each primitive's surface samples.

    Parameters
    ----------
    points : (N, 3) array_like
        The object's points (input units).
    primitives : list of sq2img.scene.Primitive
    up : (3,) sequence
    pixel : float, optional
        Pixel size (input units); default 4 point spacings (a few points fall in each pixel).
    tolerance : float, optional
        Largest depth difference that agrees; default :data:`TOLERANCE_PIXELS` pixels.
    occluders : (M, 3) array_like, optional
    seed : int
    directions : (V, 3) array_like, optional
        Unit viewing directions instead of the four sides and from above (:func:`room_views`).
    """

    def __init__(
        self,
        points: ArrayLike,
        primitives: Sequence[Primitive],
        up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
        pixel: float | None = None,
        tolerance: float | None = None,
        occluders: ArrayLike | None = None,
        seed: int = 0,
        directions: ArrayLike | None = None,
    ) -> None:
        points = np.asarray(points, dtype=np.float64)
        pixel = pixel or 4.0 * point_spacing(points, seed=seed)
        self.tolerance = tolerance or TOLERANCE_PIXELS * pixel
        self.contact = 0.5 * pixel
        samples = _primitive_samples(primitives, pixel, seed)
        both = np.concatenate([points, *samples])
        hidden = np.zeros((0, 3)) if occluders is None else np.asarray(occluders, dtype=np.float64).reshape(-1, 3)
        self.views: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # seen, occluder, (P, H, W) fit
        for direction in _views(up) if directions is None else np.asarray(directions, dtype=np.float64):
            seed_axis = np.eye(3)[int(np.argmin(np.abs(direction)))]
            a = np.cross(direction, seed_axis)
            a /= np.linalg.norm(a)
            axes = np.stack([a, np.cross(direction, a)])
            flat = both @ axes.T
            origin = flat.min(0) @ axes
            shape = tuple(np.floor((flat.max(0) - flat.min(0)) / pixel).astype(int) + 1)
            grid = (direction, axes, origin, pixel, shape)
            fits = np.stack([_zbuffer(s, *grid) for s in samples]) if samples else np.full((0, *shape), np.inf)
            self.views.append((_zbuffer(points, *grid), _zbuffer(hidden, *grid), fits))

    def _counts(self, seen, hidden, fit):
        """Disagreeing and covered pixels of one view for the fit's z-buffer ``fit``."""
        hit, got = np.isfinite(seen), np.isfinite(fit)
        gap = np.abs(np.where(hit & got, seen, 0.0) - np.where(hit & got, fit, 0.0))
        # Another object (a wall) in front of both, or touching the nearer: no camera in the room sees it.
        unseen = hidden < np.minimum(seen, fit) + self.contact
        union = (hit | got) & ~unseen
        differ = ((hit != got) | (gap > self.tolerance)) & union
        return int(differ.sum()), int(union.sum())

    def disagreement(self, keep: np.ndarray | None = None) -> float:
        """Disagreeing pixels over the covered ones, summed over the views, of the primitives ``keep``
        ((P,) bool; default all); 1.0 for none."""
        wrong = covered = 0
        for seen, hidden, fits in self.views:
            chosen = fits if keep is None else fits[keep]
            if not len(chosen):
                return 1.0
            w, c = self._counts(seen, hidden, chosen.min(0))
            wrong, covered = wrong + w, covered + c
        return wrong / max(covered, 1)

    def without_each(self, keep: np.ndarray) -> np.ndarray:
        """:meth:`disagreement` (P,) of ``keep`` less each of its primitives (inf for those not kept)."""
        count = len(keep)
        scores = np.full(count, np.inf)
        for j in np.flatnonzero(keep):
            rest = keep.copy()
            rest[j] = False
            scores[j] = self.disagreement(rest) if rest.any() else 1.0
        return scores


def view_disagreement(
    points: ArrayLike,
    primitives: Sequence[Primitive],
    up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
    pixel: float | None = None,
    tolerance: float | None = None,
    seed: int = 0,
    occluders: ArrayLike | None = None,
) -> float:
    """Share of the covered pixels where the fit's depth and the points' disagree, over five views.

    Parameters
    ----------
    points : (N, 3) array_like
        The object's points (input units).
    primitives : list of sq2img.scene.Primitive
        The fit.
    up : (3,) sequence
        Up direction (the views are its four sides and from above).
    pixel : float, optional
        Pixel size (input units); default 4 point spacings (a few points fall in each pixel).
    tolerance : float, optional
        Largest depth difference that agrees; default :data:`TOLERANCE_PIXELS` pixels.
    seed : int
    occluders : (M, 3) array_like, optional
        Other objects' points: a pixel the fit covers behind one of them is not counted (:class:`ViewCheck`).

    Returns
    -------
    float
        Disagreeing pixels (one covered, the other not, or depths more than ``tolerance`` apart)
        over the pixels either covers, summed over the views; 1.0 for an empty fit.
    """
    if not primitives:
        return 1.0
    return ViewCheck(points, primitives, up, pixel, tolerance, occluders, seed).disagreement()


def fewest_primitives(check: ViewCheck, cost: float, keep: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """The primitives a fit keeps when each must lower its :meth:`ViewCheck.disagreement` by ``cost``.

    Greedily drops the primitive whose removal raises the disagreement least while that rise is
    below ``cost`` (a blob of a k-means pile hidden by the others, a sliver).

    Returns
    -------
    keep : (P,) bool ndarray
    score : float
        The kept primitives' disagreement plus ``cost`` per primitive.
    """
    keep = np.ones(len(check.views[0][2]), dtype=bool) if keep is None else keep.copy()
    score = check.disagreement(keep)
    while keep.sum() > 1:
        without = check.without_each(keep)
        j = int(np.argmin(without))
        if without[j] - score >= cost:
            break
        keep[j], score = False, float(without[j])
    return keep, score + cost * int(keep.sum())
