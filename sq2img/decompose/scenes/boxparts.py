"""Box-like parts of a scan cluster: split it by planes until every piece lies on one box.

A mesh node's connected surfaces tell its parts apart (a table top, a leg), and the ``"part"``
preset fits each of them well. A scan's cluster tells nothing apart: the whole bed, mattress,
headboard and pillows, comes as one cloud, and a k-means start splits it into blobs that LM turns
into piles of tilted boxes. :func:`box_parts` splits the cluster the way its geometry asks: the
piece whose points lie least on its own box (principal axes, robust extent) is cut in two by the
plane across one of its box axes that leaves the fewest points off the two halves' boxes, until
every piece is a box within the tolerance, or a cut no longer helps, or the pieces are too small.
The union of the pieces' boxes is what a depth image sees; cutting a box in two costs a primitive,
not depth.
"""

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from sq2img import superquadric
from sq2img.decompose.fit.boxfit import BOX_EXPONENT, box_surface_distance, principal_box
from sq2img.scene import Primitive

# Turns about the up axis tried for an upright piece's box (1 degree steps over a quarter turn).
_TURNS = np.radians(np.arange(0, 90))

# Seam cost of a point on a face along the cut (one crossing it costs 1): cutting where two boxes'
# faces touch is right, cutting through one box's face splits it.
_PARALLEL_SEAM = 0.5
# Most cut positions tried along each axis (evenly spaced, at least a tolerance apart).
_CUTS = 40


def _percentiles(values, low, high):
    """``np.percentile(values, [low, high], axis=0)`` (linear interpolation) of ``values`` (M, 3), by one
    partial sort (this is most of the cost of the cuts' trials)."""
    m = len(values)
    at = np.array([low, high]) / 100.0 * (m - 1)
    below, above = np.floor(at).astype(int), np.ceil(at).astype(int)
    ranked = np.partition(values, np.unique(np.r_[below, above]), axis=0)
    weight = (at - below)[:, None]
    return ranked[below] + weight * (ranked[above] - ranked[below])


def _off_box(local, tolerance, low=0.5, high=99.5):
    """How far box-frame points ``local`` (M, 3) lie off their box (robust extent).

    Returns
    -------
    excess : float
        Sum of the distances beyond ``tolerance`` (input units).
    share : float
        Share of the points farther than ``tolerance``.
    """
    if len(local) < 4:
        return 0.0, 0.0
    lo, hi = _percentiles(local, low, high)
    half = np.maximum(0.5 * (hi - lo), 1e-6)
    beyond = box_surface_distance(local - 0.5 * (lo + hi), half) - tolerance
    return float(np.maximum(beyond, 0.0).sum()), float(np.mean(beyond > 0))


# Shares of the points left out at each end of every box axis when a piece is tested for being one
# box: the least off-box share over them counts, so that a wardrobe's handles (1 % of its points,
# 2 cm proud of its doors) do not pull its front face off the doors.
_TRIMS = (0.5, 1.5)


def _box_share(local, tolerance):
    """Share of the box-frame points ``local`` (M, 3) off their box, for the best of :data:`_TRIMS`."""
    return min(_off_box(local, tolerance, trim, 100.0 - trim)[1] for trim in _TRIMS)


def upright_frame(points: np.ndarray, up: Sequence[float] | np.ndarray) -> np.ndarray:
    """Box axes (3, 3) (columns; the last one ``up``) turned about ``up`` to the smallest robust footprint.

    Furniture stands upright: a box tilted to the smallest volume of a whole cluster (a bed with a
    nightstand beside it) is tilted for every part cut from it.
    """
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    seed = np.eye(3)[int(np.argmin(np.abs(up)))]
    u = np.cross(up, seed)
    u /= np.linalg.norm(u)
    v = np.cross(up, u)
    flat = np.stack([points @ u, points @ v], 1)
    c, s = np.cos(_TURNS), np.sin(_TURNS)
    # (M, T) coordinates along every turned u and v axis.
    along_u, along_v = flat[:, :1] * c + flat[:, 1:] * s, flat[:, 1:] * c - flat[:, :1] * s
    width = np.subtract(*_percentiles(along_u, 99.5, 0.5))
    depth = np.subtract(*_percentiles(along_v, 99.5, 0.5))
    t = int(np.argmin(width * depth))
    turned_u = c[t] * u + s[t] * v
    return np.stack([turned_u, np.cross(up, turned_u), up], 1)


def _piece_frame(points, up, parent, tolerance):
    """Box axes (3, 3) of ``points``: their own (upright with ``up``) or ``parent``'s (3, 3, or None),
    whichever leaves the points less far off their box. A thin slice of a bookshelf's side turns its
    own box a few degrees off the shelf's, and a merge or a cut in that frame sees a slanted panel."""
    own = principal_box(points)[0] if up is None else upright_frame(points, up)
    if parent is None:
        return own
    return min((own, parent), key=lambda frame: _off_box(points @ frame, tolerance)[0])


def point_normals(points: np.ndarray, neighbours: int = 12) -> np.ndarray:
    """Unit normals (N, 3) of ``points`` (N, 3), up to sign: the least principal axis of each
    point's ``neighbours`` nearest points."""
    from scipy.spatial import cKDTree

    count = min(neighbours, len(points))
    _, near = cKDTree(points).query(points, k=count)
    local = points[near] - points[near].mean(1, keepdims=True)
    return np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))[1][:, :, 0]


def _best_cut(
    points,
    tolerance,
    min_points,
    up=None,
    seam_weight=1.0,
    max_outliers=0.03,
    normals=None,
    sample=2000,
    seed=0,
    parent=None,
):
    """The cut of ``points`` (M, 3) that brings the points closest to the halves' boxes.

    Cuts are scored on at most ``sample`` of the points (sums scaled to all of them). The seam of
    a cut is its points within ``tolerance`` of the plane on a surface that crosses it (``normals``
    (M, 3) more than 60 degrees from the cut's axis; every point near it without normals): a face
    lying in the plane, where two boxes touch, is where the cut belongs. The piece's box axes are
    its own or ``parent`` (3, 3), the object's, whichever its points lie closer to.

    Returns
    -------
    off : float
        Sum of the distances beyond ``tolerance`` of the points to the piece's box (its axes:
        principal, or upright with ``up``).
    share : float
        Share of the points farther than ``tolerance`` from that box.
    cut : (M,) bool ndarray or None
        The side of every point of the best cut (None when no cut leaves both halves ``min_points``).
    cut_off : float
        ``off`` of the two halves' boxes (in the piece's box frame) plus the seam cost, for that cut.
    peel : (M,) bool ndarray or None
        The side of every point of the best cut that leaves one half a box (at most
        ``max_outliers`` of its points off it, and a tenth of the points) and the other no worse
        than the piece: a table top cut from its legs and shelf, which no single cut makes boxes.
    """
    pick, crossing = points, normals
    if len(points) > sample:
        index = np.random.default_rng(seed).choice(len(points), sample, replace=False)
        pick, crossing = points[index], None if normals is None else normals[index]
    weight = len(points) / len(pick)
    frame = _piece_frame(pick, up, parent, tolerance)
    local = pick @ frame
    # Seam cost per point and cut axis: 1 on a surface crossing the cut, PARALLEL_SEAM on one along it.
    crossing = (
        np.ones((len(pick), 3)) if crossing is None else np.where(np.abs(crossing @ frame) < 0.5, 1.0, _PARALLEL_SEAM)
    )
    off, share = _off_box(local, tolerance)[0], _box_share(local, tolerance)
    found = {"cut": [off, None], "peel": [np.inf, None]}  # cost and (axis, position) of each kind

    def trial(axis, position):
        along = local[:, axis]
        below = along < position
        sizes = (int(below.sum()), len(pick) - int(below.sum()))
        if min(sizes) * weight < min_points:
            return
        halves = [_off_box(local[below], tolerance), _off_box(local[~below], tolerance)]
        seam = seam_weight * tolerance * crossing[np.abs(along - position) < tolerance, axis].sum()
        total = halves[0][0] + halves[1][0] + seam
        if total < found["cut"][0]:
            found["cut"] = [total, (axis, position)]
        for k in (0, 1):
            boxed = halves[k][1] <= max_outliers and sizes[k] >= 0.1 * len(pick)
            if boxed and halves[1 - k][0] <= off and total < found["peel"][0]:
                found["peel"] = [total, (axis, position)]

    step = {}
    for axis in range(3):
        low, high = local[:, axis].min(), local[:, axis].max()
        steps = max(int(min(_CUTS, (high - low) / tolerance)), 1)
        step[axis] = (high - low) / steps
        for position in low + step[axis] * np.arange(1, steps):
            trial(axis, position)
    for kind in ("cut", "peel"):  # then around the best of each, in quarter steps
        if found[kind][1] is not None:
            axis, position = found[kind][1]
            for shift in np.r_[-3:0, 1:4] * 0.25 * step[axis]:
                trial(axis, position + shift)
    sides = {k: None if v[1] is None else points @ frame[:, v[1][0]] < v[1][1] for k, v in found.items()}
    return off * weight, share, sides["cut"], found["cut"][0] * weight, sides["peel"]


def box_parts(
    points: ArrayLike,
    tolerance: float,
    up: Sequence[float] | np.ndarray | None = None,
    max_parts: int = 12,
    min_points: int = 30,
    max_outliers: float = 0.03,
    min_gain: float = 0.2,
    seam_weight: float = 1.0,
    merge_cost: float | None = 0.01,
) -> np.ndarray:
    """Part id (N,) of every point of ``points``: pieces that each lie on one box.

    Parameters
    ----------
    points : (N, 3) array_like
        One object's points (input units).
    tolerance : float
        Distance within which a point lies on its piece's box (input units).
    up : (3,) sequence, optional
        Up direction: boxes stand upright (turned about it only); default the principal axes.
    max_parts : int
        Most pieces.
    min_points : int
        Fewest points of a piece.
    max_outliers : float
        A piece with at most this share of its points off its box is not cut.
    min_gain : float
        A cut is made only when it lowers the piece's cost by at least this share (a round piece,
        which no cut makes a box, stays whole).
    seam_weight : float
        Cost of a cut: each point within ``tolerance`` of its plane on a surface crossing it counts
        as this many tolerances off a box, so that cuts go through gaps, thin joints (between a bed
        and its nightstand, under a table top) and faces that touch, rather than through the middle
        of a surface.
    merge_cost : float or None
        After the cuts, touching pieces that one box fits are merged back while a merge costs at
        most this share of the points a tolerance each (:func:`merged_parts`); None keeps every cut.

    Returns
    -------
    (N,) int ndarray
        Ids ``0..K-1``, by decreasing size.
    """
    points = np.asarray(points, dtype=np.float64)
    normals = point_normals(points) if seam_weight else None
    whole = principal_box(points)[0] if up is None else upright_frame(points, up)
    pieces = [np.arange(len(points))]
    # Per piece: (points off its box, a worthwhile cut or None); cut the worst piece first.
    plans: list[tuple[float, np.ndarray | None] | None] = [None]
    while len(pieces) < max_parts:
        for k, piece in enumerate(pieces):
            if plans[k] is None:
                off, share, side, cut_off, peel = _best_cut(
                    points[piece],
                    tolerance,
                    min_points,
                    up,
                    seam_weight,
                    max_outliers,
                    None if normals is None else normals[piece],
                    parent=whole,
                )
                if share <= max_outliers:
                    side = None
                elif side is None or cut_off > (1 - min_gain) * off:
                    side = peel
                plans[k] = (off, side)
        cuts = [plan for plan in plans if plan is not None]  # every piece has its plan now
        open_ = [k for k, (_, side) in enumerate(cuts) if side is not None]
        if not open_:
            break
        k = max(open_, key=lambda j: cuts[j][0])
        piece, chosen = pieces[k], cuts[k][1]
        assert chosen is not None  # k is open
        pieces[k : k + 1] = [piece[chosen], piece[~chosen]]
        plans[k : k + 1] = [None, None]
    pieces = [part for piece in pieces for part in _components(points, piece, 4.0 * tolerance, min_points // 3)]
    if merge_cost is not None:
        pieces = merged_parts(points, pieces, tolerance, up, merge_cost, MERGE_OUTLIERS, whole)
    labels = np.zeros(len(points), dtype=int)
    for k, piece in enumerate(sorted(pieces, key=len, reverse=True)):
        labels[piece] = k
    return labels


def _components(points, piece, reach, min_points):
    """``piece`` (indices into ``points``) split into its parts that no points within ``reach`` join
    (two chair legs that one cut left together), those of at least ``min_points``; the smaller ones
    stay with the largest."""
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(points[piece]).query_pairs(reach, output_type="ndarray")
    graph = _adjacency(pairs, len(piece))
    count, labels = connected_components(graph, directed=False)
    if count == 1:
        return [piece]
    sizes = np.bincount(labels)
    big = np.flatnonzero(sizes >= min_points)
    if len(big) < 2:
        return [piece]
    labels = np.where(np.isin(labels, big), labels, int(np.argmax(sizes)))
    return [piece[labels == k] for k in np.unique(labels)]


def _adjacency(pairs, count):
    """Sparse (count, count) adjacency of the index ``pairs`` (P, 2)."""
    from scipy.sparse import coo_matrix

    ones = np.ones(len(pairs), dtype=np.int8)
    return coo_matrix((ones, (pairs[:, 0], pairs[:, 1])), shape=(count, count))


# Most share of a merged piece's points off its box (:func:`merged_parts`). Chosen on tuning rooms
# (benchmarks/eval_box_parts.py): the slabs a bed frame is cut into, with the mattress's and the
# headboard's points that the cuts left on them, lie 12 % off the frame's box, which is right to
# merge; a bookshelf's sides, back and shelves lie 32 % off its whole box, which is not.
MERGE_OUTLIERS = 0.15

# Most points a merged piece's box axes are searched on.
_FRAME_SAMPLE = 1000


def _robust_box(points, up, parent, tolerance):
    """(frame (3, 3), centre (3,) in the frame, half sizes (3,)) of the robust box of ``points``
    (axes by :func:`_piece_frame`)."""
    step = max(len(points) // _FRAME_SAMPLE, 1)  # the axes from a subsample: they are most of the cost
    frame = _piece_frame(points[::step], up, parent, tolerance)
    lo, hi = _percentiles(points @ frame, 0.5, 99.5)
    return frame, 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), 1e-6)


def _box_surface(box, spacing):
    """Samples (M, 3) of the faces of ``box`` (as :func:`_robust_box`), on a grid ``spacing`` apart."""
    frame, centre, half = box
    faces = []
    for axis in range(3):
        a, b = [i for i in range(3) if i != axis]
        grid = [np.linspace(-half[i], half[i], max(int(2 * half[i] / spacing) + 1, 2)) for i in (a, b)]
        ua, ub = (g.ravel() for g in np.meshgrid(*grid))
        for sign in (-1.0, 1.0):
            local = np.empty((len(ua), 3))
            local[:, a], local[:, b], local[:, axis] = ua, ub, sign * half[axis]
            faces.append(local)
    return (np.concatenate(faces) + centre) @ frame.T


def _inside(samples, box, margin):
    """(M,) bool: ``samples`` (M, 3) within ``box`` grown by ``margin``."""
    frame, centre, half = box
    return (np.abs(samples @ frame - centre) <= half + margin).all(1)


def _part_cost(points, box, tree, others, tolerance, spacing):
    """How far a part's points lie off its box plus how far its box's faces lie from every point
    of the object (``tree``), but where another part's box (``others``) hides them (input units)."""
    frame, centre, half = box
    off = box_surface_distance(points @ frame - centre, half) - tolerance
    samples = _box_surface(box, spacing)
    for other in others:
        samples = samples[~_inside(samples, other, tolerance)]
    far = tree.query(samples)[0] - 2 * tolerance if len(samples) else np.zeros(0)
    return float(np.maximum(off, 0).sum() + np.maximum(far, 0).sum())


def merged_parts(
    points: np.ndarray,
    pieces: list[np.ndarray],
    tolerance: float,
    up: Sequence[float] | np.ndarray | None = None,
    merge_cost: float = 0.01,
    max_outliers: float = 0.15,
    frame: np.ndarray | None = None,
) -> list[np.ndarray]:
    """``pieces`` (index arrays into ``points`` (N, 3)) with touching ones merged where one box fits both.

    A top-down cut cannot take back a cut that a later cut made pointless: a bed frame cut from
    its headboard in two steps comes back as four slabs, each on one face of the frame's box. Two
    pieces whose bounds touch (within ``tolerance``) and whose points lie on one box (at most
    ``max_outliers`` of them off it) are merged, cheapest first, while the merge adds at most
    ``merge_cost`` times ``N`` tolerances to the cost of the two: the points' distances beyond
    ``tolerance`` off the merged box, plus its faces' distances beyond two tolerances from every
    point of the object where no other piece's box hides them (an L of two plates is not one
    block: the block's top and back faces have no points). A piece's box
    has its own axes or ``frame``'s (3, 3, the object's), whichever its points lie closer to.

    Returns
    -------
    list of (M_k,) int ndarray
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    spacing = 2.0 * tolerance  # the boxes' faces sampled that far apart, each sample worth four
    parts = {k: (piece, _robust_box(points[piece], up, frame, tolerance)) for k, piece in enumerate(pieces)}
    budget = merge_cost * len(points) * tolerance

    def cost(piece, box, skip):
        others = [b for j, (_, b) in parts.items() if j not in skip]
        return 4.0 * _part_cost(points[piece], box, tree, others, tolerance, spacing)

    def touch(a, b):
        (pa, _), (pb, _) = parts[a], parts[b]
        gap = np.maximum(points[pa].min(0) - points[pb].max(0), points[pb].min(0) - points[pa].max(0))
        return bool((gap <= tolerance).all())

    def plan(a, b):  # (cost rise, merged piece, its box); an infinite rise where the two are not one box
        both = np.concatenate([parts[a][0], parts[b][0]])
        box = _robust_box(points[both], up, frame, tolerance)
        if _box_share(points[both] @ box[0], tolerance) > max_outliers:
            return np.inf, both, box
        return cost(both, box, {a, b}) - own[a] - own[b], both, box

    own = {k: cost(piece, box, {k}) for k, (piece, box) in parts.items()}
    plans = {(a, b): plan(a, b) for a in parts for b in parts if a < b and touch(a, b)}
    fresh = len(pieces)
    while plans:
        (a, b), (rise, both, box) = min(plans.items(), key=lambda item: item[1][0])
        if rise > budget:
            break
        del parts[a], parts[b]
        plans = {pair: p for pair, p in plans.items() if a not in pair and b not in pair}
        parts[fresh] = (both, box)
        own[fresh] = cost(both, box, {fresh})
        plans.update({(k, fresh): plan(k, fresh) for k in parts if k != fresh and touch(k, fresh)})
        fresh += 1
    return [piece for piece, _ in parts.values()]


# Largest exponent of a box-like primitive (squared_boxes); the corpus's cushions are 0.3 round.
SQUARE_EXPONENT = 0.25
# A box axis this close to the up direction is turned onto it (squared_boxes): furniture stands upright.
UPRIGHT_SNAP = np.radians(5.0)
# Points of a box's face: normals within this angle of its axis, within this many tolerances of it.
_FACE_NORMAL = np.cos(np.radians(30.0))
_FACE_BAND = 2.0
# Fewest points on a face to place it (a face with fewer keeps its place: one against a wall).
_FACE_POINTS = 8


def _upright(rotation, up):
    """``rotation`` (3, 3) turned so that its axis nearest ``up`` lies on it, when within
    :data:`UPRIGHT_SNAP`; else unchanged."""
    along = rotation.T @ up
    j = int(np.argmax(np.abs(along)))
    target = np.sign(along[j]) * up
    axis = np.cross(rotation[:, j], target)
    sine = float(np.linalg.norm(axis))
    if sine < 1e-12 or np.arcsin(min(sine, 1.0)) > UPRIGHT_SNAP:
        return rotation
    axis /= sine
    cosine = float(rotation[:, j] @ target)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return (np.eye(3) + sine * k + (1 - cosine) * (k @ k)) @ rotation


def squared_boxes(
    points: ArrayLike,
    primitives: Sequence[Primitive],
    tolerance: float,
    up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
    normals: ArrayLike | None = None,
) -> list[Primitive]:
    """``primitives`` with each box-like one stood upright and its faces on its points' surfaces.

    A box from the robust extent of its points (or from LM) sits a noise width or a handle proud
    of the surface it stands for: the 99.5th percentile of a wardrobe's front is its handles, 2 cm
    before its doors, which a camera beside it sees as a strip of wrong depth along its edge; a
    part cut from a tilted box inherits a degree of tilt. Each primitive whose exponents are at most
    :data:`SQUARE_EXPONENT` has its axis nearest ``up`` turned onto it when within
    :data:`UPRIGHT_SNAP`, and each of its faces moved to the median of the points it owns (nearest
    to it of all the primitives) that face the same way, within two ``tolerance`` of the face, on
    its half of the box and on its rectangle (at least a few of them; the others stay: a face
    against a wall has none).

    Parameters
    ----------
    points : (N, 3) array_like
        The object's points (input units).
    primitives : sequence of sq2img.scene.Primitive
    tolerance : float
        Distance within which a point lies on a face (input units).
    up : (3,) sequence
    normals : (N, 3) array_like, optional
        Unit normals of ``points`` (up to sign); default :func:`point_normals`.

    Returns
    -------
    list of sq2img.scene.Primitive
        In order; the primitives that are not box-like as given.
    """
    points = np.asarray(points, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    if not primitives or len(points) < _FACE_POINTS:
        return list(primitives)
    normals = point_normals(points) if normals is None else np.asarray(normals, dtype=np.float64)
    poses = [(p.rotation_matrix, np.asarray(p.translation, dtype=np.float64)) for p in primitives]
    distance = np.stack(
        [
            superquadric.radial_distance((points - t) @ r, p.scale, p.exponents)
            for p, (r, t) in zip(primitives, poses, strict=True)
        ]
    )
    owner = np.argmin(distance, 0)
    squared = []
    for j, (prim, (rotation, centre)) in enumerate(zip(primitives, poses, strict=True)):
        if max(prim.exponents) > SQUARE_EXPONENT:
            squared.append(prim)
            continue
        rotation = _upright(rotation, up)
        mine = owner == j
        local, facing = (points[mine] - centre) @ rotation, np.abs(normals[mine] @ rotation)
        half = np.asarray(prim.scale, dtype=np.float64)
        low, high = -half.copy(), half.copy()
        for a in range(3):
            others = [b for b in range(3) if b != a]
            on_rectangle = (np.abs(local[:, others]) <= half[others] + tolerance).all(1)
            on_rectangle &= facing[:, a] >= _FACE_NORMAL
            for bound, side in ((low, -1.0), (high, 1.0)):
                # On the face's own half: both faces of a leg lie within the band of either.
                along = side * local[:, a]
                near = on_rectangle & (along > 0) & (np.abs(along - half[a]) <= _FACE_BAND * tolerance)
                if near.sum() >= _FACE_POINTS:
                    bound[a] = float(np.median(local[near, a]))
        new_half = np.maximum(0.5 * (high - low), 0.25 * tolerance)
        shift = rotation @ (0.5 * (low + high))
        squared.append(Primitive.from_arrays(new_half, prim.exponents, rotation, centre + shift))
    return squared


def piece_boxes(
    points: ArrayLike, labels: ArrayLike, tolerance: float, up: Sequence[float] | np.ndarray | None = None
) -> list[Primitive]:
    """The robust box of every part of ``points`` (N, 3) by ``labels`` (N,): upright with ``up`` (or
    on the object's axes, whichever its points lie closer to), spanning the 0.5th to 99.5th
    percentiles of its points, with box exponents.

    A part seen from one or two sides (a bed's frame under its mattress, beside the floor) fails the
    one-box test's completeness, and LM rounds it to a blob that leaves the floor showing under
    its edge; its box is what :func:`sq2img.decompose.scenes.scan.choose_fits` offers the view
    check beside the fit, which then keeps whichever a depth image shows better.

    Returns
    -------
    list of sq2img.scene.Primitive
        One per part of at least 4 points, in label order.
    """
    points = np.asarray(points, dtype=np.float64)
    labels = np.asarray(labels)
    whole = principal_box(points)[0] if up is None else upright_frame(points, up)
    boxes = []
    for v in np.unique(labels):
        piece = points[labels == v]
        if len(piece) < 4:
            continue
        frame, centre, half = _robust_box(piece, up, whole, tolerance)
        boxes.append(Primitive.from_arrays(half, (BOX_EXPONENT, BOX_EXPONENT), frame, frame @ centre))
    return boxes
