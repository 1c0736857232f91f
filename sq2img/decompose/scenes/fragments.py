"""Joining the fragments that segmenting a scene leaves: pieces of one object that came back as many.

Density clustering, the crease split and the split of what rests on tops
(:func:`sq2img.decompose.scenes.segment.segment_scene`) leave pieces that are no object of their
own: scraps of a rug seen between furniture legs, a table's top in flat slices, a sofa's arm
parted from its seat, a lamp's cap. :func:`join_fragments` joins each to the object it belongs to,
by what a piece of furniture physically is (smallest piece first, until nothing joins):

- a **rug scrap** (low, flat) joins the rug whose outline across the floor holds it or that it
  continues; a scrap no rug takes that is narrower than a rug is floor (dropped);
- a **flat piece** (a slice of a top) lying in the plane of a neighbour's top joins it;
- a piece that **hovers** (not on the floor, not resting on a neighbour's top, not against a wall:
  the underside of a table's top, a lamp's cap) joins the neighbour it touches most;
- a **slab** narrower than furniture standing flush along a neighbour's side (a sofa's arm, a
  toilet's tank) joins it; a nightstand, a ball, a chair tucked under a table are wider, or touch
  their neighbour at a point or not at all, and stay apart; what rests on a top (a lamp on a
  nightstand, books on a shelf) never joins what it rests on;
- a **tiny** piece (smaller than an object can be, in point spacings) joins the object it touches,
  or is dropped.

Touching is measured within ``reach`` point spacings (a scan's sampling leaves gaps of a couple of
spacings between the pieces of one surface); sizes of things are in the input's units (metres).
"""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sq2img.decompose.scenes.boxparts import point_normals
from sq2img.decompose.scenes.support import renumbered
from sq2img.errors import Sq2imgError
from sq2img.limits import check_positive


@dataclass(frozen=True)
class FragmentOptions:
    """Settings of :func:`join_fragments`.

    Attributes
    ----------
    reach : float
        Two pieces touch where their points come within this many point spacings.
    flat : float
        Largest height range (2-98 %, input units) of a flat piece.
    level : float
        Largest height difference (input units) between a flat piece and the top it lies in.
    rug_height : float
        Highest top (98 %, above the floor) of a rug scrap (input units).
    rug_width : float
        Smallest width both ways of a rug (input units): a narrower low scrap that no rug takes is floor.
    standing : float
        Highest base (2 %, above the floor) of a piece that stands on the floor (input units).
    slab : float
        A piece narrower than this (input units) across its own footprint is not furniture.
    along : float
        Share of a slab's length its contact with a neighbour must run along.
    wall : float
        A piece within this many point spacings of a wall hangs on it (a painting, a shelf).
    hold : float
        Largest gap (input units) across which a piece in the air that touches nothing joins what
        holds it from above (a lamp's stem under its shade).
    rod : float
        Widest (input units, both ways across the floor) piece in the air that joins what holds it.
    plate : float
        Thickest (input units, 2-98 % of its height) piece in the air that joins what it touches.
    tiny : float
        A piece whose extent is below this many point spacings every way is tiny.
    min_points : int
        A piece of fewer points is tiny.
    """

    reach: float = 3.0
    flat: float = 0.015
    level: float = 0.008
    rug_height: float = 0.03
    rug_width: float = 0.25
    standing: float = 0.05
    slab: float = 0.25
    along: float = 0.6
    wall: float = 3.0
    hold: float = 0.15
    rod: float = 0.1
    plate: float = 0.1
    tiny: float = 5.0
    min_points: int = 30

    def __post_init__(self) -> None:
        check_positive(
            self,
            ("reach", "flat", "level", "rug_height", "rug_width", "standing", "slab", "wall", "hold", "rod", "plate"),
        )
        if not 0 < self.along <= 1:
            raise Sq2imgError(f"FragmentOptions: along={self.along!r}: must be in (0, 1]")


# What join_fragments does with a piece: join another cluster (its id), or drop it (_DROP).
_DROP = -1


def join_fragments(
    points: np.ndarray,
    labels: np.ndarray,
    planes: Sequence,
    spacing: float,
    up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
    options: FragmentOptions | None = None,
) -> tuple[np.ndarray, int]:
    """Instance ids (N,) with the fragments of ``labels`` joined to their objects (see the module).

    Parameters
    ----------
    points : (N, 3) ndarray
        The whole scene.
    labels : (N,) int ndarray
        Cluster ids, -1 for the shell and noise; not modified.
    planes : sequence of sq2img.decompose.scenes.segment.Plane
        The room's structural planes: heights are measured from the floor's, and what is near a
        wall's hangs on it.
    spacing : float
        Point spacing.
    up : (3,) sequence
    options : FragmentOptions, optional

    Returns
    -------
    labels : (N,) int ndarray
        0, 1, ... by decreasing size, -1 where ``labels`` is and for dropped pieces.
    dropped : int
        Points of the pieces dropped (floor scraps, tiny pieces touching nothing).
    """
    options = options or FragmentOptions()
    labels = np.asarray(labels).copy()
    if int(labels.max(initial=-1)) < 1:
        return labels, 0
    scene = _Scene(points, labels, planes, spacing, up, options)
    dropped = 0
    joined = True
    while joined:
        joined = False
        for a in scene.by_size():
            found = scene.target(a)
            if found is None:
                continue
            target = found[0]
            if target == _DROP:
                dropped += int((scene.labels == a).sum())
            scene.labels[scene.labels == a] = target
            joined = True
            break
    return renumbered(scene.labels), dropped


class _Scene:
    """The clusters of a scene and what :func:`join_fragments` asks of them."""

    def __init__(self, points, labels, planes, spacing, up, options):
        from scipy.spatial import cKDTree

        up = np.asarray(up, np.float64) / np.linalg.norm(up)
        self.points, self.labels, self.spacing, self.options = points, labels, spacing, options
        floors = [p for p in planes if p.label == "floor"]
        objects = np.flatnonzero(labels >= 0)
        if floors:
            self.height = points @ floors[0].normal - floors[0].offset
        else:
            self.height = points @ up - float(np.min(points[objects] @ up))
        self.walls = [(p.normal, p.offset) for p in planes if p.label == "wall"]
        across = np.linalg.svd(np.eye(3) - np.outer(up, up))[0][:, :2]
        self.plan = points @ across
        self.facing = np.zeros(len(points), bool)
        self.facing[objects] = np.abs(point_normals(points[objects]) @ up) > 0.9
        pairs = cKDTree(points[objects]).query_pairs(options.reach * spacing, output_type="ndarray")
        pairs = objects[pairs]
        # Pairs of points of two clusters, both ways: (this point, the other's point).
        cross = pairs[labels[pairs[:, 0]] != labels[pairs[:, 1]]]
        self.cross = np.concatenate([cross, cross[:, ::-1]])

    def by_size(self) -> list[int]:
        values, counts = np.unique(self.labels[self.labels >= 0], return_counts=True)
        return [int(v) for v in values[np.argsort(counts, kind="stable")]]

    def members(self, a: int) -> np.ndarray:
        return np.flatnonzero(self.labels == a)

    def contacts(self, a: int) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Neighbour -> (the points of ``a`` within reach of it, its points within reach of ``a``)."""
        mine = self.labels[self.cross[:, 0]] == a
        other = self.labels[self.cross[mine, 1]]
        keep = (other != a) & (other >= 0)  # not itself, nor a piece dropped
        pairs, other = self.cross[mine][keep], other[keep]
        return {int(b): (np.unique(pairs[other == b, 0]), np.unique(pairs[other == b, 1])) for b in np.unique(other)}

    def is_low(self, a: int) -> bool:
        """Whether ``a`` lies on the floor: a rug, a scrap of one."""
        return bool(np.percentile(self.height[self.members(a)], 98) <= self.options.rug_height)

    def is_rug(self, a: int) -> bool:
        return self.is_low(a) and bool(_widths(self.plan[self.members(a)]).min() >= self.options.rug_width)

    def target(self, a: int) -> tuple[int, str] | None:
        """What ``a`` joins (a cluster id or ``_DROP``) and why, or None when it is an object of its own."""
        o = self.options
        idx = self.members(a)
        height = self.height[idx]
        base, top = np.percentile(height, [2, 98])
        near = self.contacts(a)
        if top <= o.rug_height:
            return self._rug_for(a, idx, near)
        # Only a low piece joins a rug or a scrap: the rest of what touches one stands on it.
        near = {b: c for b, c in near.items() if not self.is_low(b)}
        if top - base <= o.flat:
            level = float(np.median(height))
            for b in sorted(near, key=lambda k: -len(near[k][0])):
                if len(self.members(b)) > len(idx) and self._top_at(near[b][1], level):
                    return b, "flat in its top"
        # What stands on the floor rests on nothing else (the underside of a sofa's seat beside
        # its arm, at the arm's base, is no top).
        rests = self._rests(idx, base, near) if base > o.standing else set()
        if base > o.standing and not rests and not self._on_wall(idx):
            # A plate or a small piece in the air that rests on nothing and hangs on no wall is a part
            # of what it touches (the underside of a table's top); a rod, of what holds it from
            # above across a gap (a lamp's stem under its shade). Anything larger may stand on
            # what the scan missed (a chair whose legs are hidden).
            if near and (top - base <= o.plate or len(idx) < 2 * o.min_points):
                return max(near, key=lambda k: len(near[k][0])), "in the air, touching"
            if not near and _widths(self.plan[idx]).max() < o.rod:
                holder = self._holder(a, idx)
                if holder is not None:
                    return holder, "in the air, held"
        for b in sorted(near, key=lambda k: -len(near[k][0])):
            if b not in rests and len(self.members(b)) > len(idx) and self._slab_along(idx, b, near[b][0]):
                return b, "slab along it"
        if len(idx) < o.min_points or np.ptp(self.points[idx], 0).max() < o.tiny * self.spacing:
            return (max(near, key=lambda k: len(near[k][0])), "tiny") if near else (_DROP, "tiny, alone")
        return None

    def _rug_for(self, a, idx, near):
        """The rug a low flat piece joins, ``_DROP`` for a floor scrap, None for a rug of its own."""
        from scipy.spatial import Delaunay, QhullError

        level = float(np.median(self.height[idx]))
        for b in self.by_size()[::-1]:
            if b == a or len(self.members(b)) <= len(idx) or not self.is_rug(b):
                continue
            if b in near and self._top_at(near[b][1], level):
                return b, "rug scrap, continues it"
            theirs = self.members(b)
            try:
                outline = Delaunay(self.plan[theirs[:: max(1, len(theirs) // 3000)]])
            except QhullError:
                continue
            if np.mean(outline.find_simplex(self.plan[idx]) >= 0) >= 0.5:
                return b, "rug scrap, in its outline"
        return (_DROP, "floor scrap") if _widths(self.plan[idx]).min() < self.options.rug_width else None

    def _holder(self, a, idx):
        """The nearest object within ``hold`` above the piece whose outline across the floor holds
        it (a lamp's shade over its stem; what is below a piece in the air, a monitor over a desk,
        rests on it on what the scan missed)."""
        from scipy.spatial import Delaunay, QhullError, cKDTree

        best, gap = None, self.options.hold
        top = np.percentile(self.height[idx], 98)
        for b in self.by_size():
            theirs = self.members(b)
            if b == a or np.percentile(self.height[theirs], 2) < top - self.options.level:
                continue
            distance = float(cKDTree(self.points[theirs]).query(self.points[idx])[0].min())
            if distance >= gap:
                continue
            try:
                outline = Delaunay(self.plan[theirs[:: max(1, len(theirs) // 3000)]])
            except QhullError:
                continue
            if np.mean(outline.find_simplex(self.plan[idx]) >= 0) >= 0.5:
                best, gap = b, distance
        return best

    def _top_at(self, theirs, level):
        """Whether the points ``theirs`` hold a top (up-facing) whose height is ``level``, within
        ``level`` of the options (a keyboard's top 2 cm over its desk's is not in it)."""
        at = theirs[(np.abs(self.height[theirs] - level) <= 2.0 * self.spacing) & self.facing[theirs]]
        return len(at) >= 3 and abs(float(np.median(self.height[at])) - level) <= self.options.level

    def _rests(self, idx, base, near):
        """The neighbours on whose top the piece's base rests (a lamp on a nightstand, books on a shelf)."""
        from scipy.spatial import cKDTree

        band = max(2.0 * self.spacing, 0.02)
        bottom = idx[self.height[idx] <= base + band]
        plan_tree = cKDTree(self.plan[idx])
        found = set()
        for b, (mine, theirs) in near.items():
            if not np.isin(mine, bottom).any():
                continue
            under = theirs[(self.height[theirs] <= base + self.options.level) & (self.height[theirs] >= base - band)]
            under = self._tops(b, under[self.facing[under]])
            # The top shows around the base only (what rests on it hides the rest): a few points,
            # off the piece's own footprint (a board's underside lies under its top face).
            if len(under) and np.sum(plan_tree.query(self.plan[under])[0] > self.spacing) >= max(5, 0.1 * len(bottom)):
                found.add(b)
        return found

    def _tops(self, b, rows, clear=0.25):
        """The points ``rows`` of ``b`` (horizontal ones) that nothing of ``b`` covers within
        ``clear`` above (input units): a top, not an underside with its object's top over it."""
        from scipy.spatial import cKDTree

        if len(rows) == 0:
            return rows
        theirs = self.members(b)
        near = cKDTree(self.plan[theirs]).query_ball_point(self.plan[rows], 1.5 * self.spacing)
        rise = [self.height[theirs[n]] - self.height[r] for r, n in zip(rows, near, strict=True)]
        covered = np.array([bool(np.any((d > 2.0 * self.spacing) & (d < clear))) for d in rise])
        return rows[~covered]

    def _on_wall(self, idx):
        reach = self.options.wall * self.spacing
        return any(float(np.min(self.points[idx] @ n - offset)) <= reach for n, offset in self.walls)

    def _slab_along(self, idx, b, contact):
        """Whether the piece's own footprint (off ``b``'s) is a slab narrower than furniture whose
        contact with ``b`` runs along its length (a sofa's arm)."""
        cell = self.options.reach * self.spacing
        theirs = {tuple(c) for c in np.floor(self.plan[self.members(b)] / cell).astype(int)}
        keys = np.floor(self.plan[idx] / cell).astype(int)
        own = np.array([tuple(k) not in theirs for k in keys])
        if own.sum() < max(self.options.min_points, 0.3 * len(idx)):
            return False
        widths, axes, centre = _widths(self.plan[idx][own], frame=True)
        if widths.min() >= self.options.slab or widths.max() < 2.0 * widths.min():
            return False
        along = (self.plan[contact] - centre) @ axes[0]
        return bool(np.ptp(along) >= self.options.along * widths.max()) if len(contact) >= 5 else False


def _widths(plan, frame=False):
    """2-98 % extents (2,) of ``plan`` (M, 2) along its principal axes, longest first (with the
    axes (2, 2) and centre (2,) when ``frame``)."""
    centre = plan.mean(0)
    axes = np.linalg.svd(plan[:: max(1, len(plan) // 2000)] - centre, full_matrices=False)[2]
    along = (plan - centre) @ axes.T
    widths = np.percentile(along, 98, axis=0) - np.percentile(along, 2, axis=0)
    return (widths, axes, centre) if frame else widths
