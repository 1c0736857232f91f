"""What rests on what in a scene cloud: the floor's own layer, rugs on it, and objects on tops.

:func:`sq2img.decompose.scenes.segment.segment_scene` uses these after the room shell is found:

- :func:`floor_layer`: the floor's plane and thickness from its lowest layer, so that the
  floor keeps only its own points (its RANSAC band, a few point spacings thick, would also take a
  rug and the lowest centimetres of every piece of furniture);
- :func:`rug_pieces` and :func:`joined_rugs`: rugs and mats, thin up-facing layers just above
  that floor, as objects of their own;
- :func:`attach`: the other low points go to the object above or beside them, one spacing at a
  time, so that they never join two objects;
- :func:`split_resting`: what rests on a horizontal top of a cluster (a lamp on a nightstand,
  books on a shelf, a monitor on a desk), split off.

Distances are in point spacings of the cloud, except the few sizes of things (a rug's smallest
width, a resting object's smallest height) that are absolute, in the input's units (metres).
"""

from collections.abc import Sequence

import numpy as np

from sq2img.decompose.scenes.boxparts import point_normals, upright_frame


def components(points: np.ndarray, radius: float, min_points: int = 1) -> np.ndarray:
    """Connected components (ids 0, 1, ... by decreasing size; -1 below ``min_points``) of
    ``points`` (N, 3) linked within ``radius`` (input units)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    if len(points) == 0:
        return np.zeros(0, int)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points),) * 2)
    _, labels = connected_components(graph, directed=False)
    values, counts = np.unique(labels, return_counts=True)
    labels[np.isin(labels, values[counts < min_points])] = -1
    return renumbered(labels)


def renumbered(labels: np.ndarray) -> np.ndarray:
    """``labels`` (N,) int renumbered 0, 1, ... by decreasing size, ties by first id (-1 kept)."""
    values, counts = np.unique(labels[labels >= 0], return_counts=True)
    remap = np.full(int(labels.max()) + 2 if len(values) else 1, -1)
    remap[values[np.argsort(-counts, kind="stable")]] = np.arange(len(values))
    return np.where(labels >= 0, remap[np.maximum(labels, 0)], -1)


def _plan(points, up):
    """Coordinates (N, 2) of ``points`` (N, 3) on two axes perpendicular to ``up``."""
    seed = np.eye(3)[int(np.argmin(np.abs(up)))]
    u = np.cross(up, seed)
    u /= np.linalg.norm(u)
    return np.stack([points @ u, points @ np.cross(up, u)], 1)


def floor_layer(
    points: np.ndarray,
    normal: np.ndarray,
    offset: float,
    spacing: float,
    cell: float = 10.0,
    rounds: int = 2,
    upright: np.ndarray | None = None,
) -> tuple[np.ndarray, float, float]:
    """The floor's own plane and thickness, from the points of its RANSAC band.

    The band holds the floor and what lies on it (a rug 1 cm thick, the feet of furniture), and a
    rug may hold more points than the floor it covers. The floor is the LOWEST layer: the band is
    cut into square cells ``cell`` point spacings wide; the noise is the robust spread of the points
    about their cell's median height (a cell is floor or rug, rarely both); the floor's cells are
    those whose median lies within 2 noise of the lowest 5 % of cell medians, and the plane is refit
    to their points. A wall is the back-most layer of its band the same way (``normal`` into the
    room; what stands against it, a headboard, a bookshelf's back, lies in front), refit vertical
    with ``upright``.

    Parameters
    ----------
    points : (M, 3) ndarray
        The floor plane's band (its RANSAC inliers).
    normal : (3,) ndarray
        Unit normal, up.
    offset : float
        The band's plane ``normal . x = offset``.
    spacing : float
        The cloud's point spacing.
    cell : float
        Cell width in point spacings.
    rounds : int
    upright : (3,) ndarray, optional
        A unit direction the plane must contain (the up axis, for a wall).

    Returns
    -------
    normal : (3,) ndarray
    offset : float
    thickness : float
        Points less than this above the plane are floor: 1.5 noise (at least 0.05 spacing, for
        noise-free clouds), which leaves 7 % of the floor's points above it, too sparse to link
        into a rug, and a 1 cm rug's points over 2 mm noise above it.
    """
    from scipy import ndimage

    plan = _plan(points, normal)
    _, inverse, counts = np.unique(
        np.floor(plan / (cell * spacing)).astype(int), axis=0, return_inverse=True, return_counts=True
    )
    inverse = inverse.ravel()
    index = np.arange(len(counts))
    sigma = 0.0
    for _ in range(rounds):
        height = points @ normal - offset
        median = np.asarray(ndimage.median(height, inverse, index))
        busy = counts >= 3
        if not busy.any():
            break
        spread = np.abs(height - median[inverse])[busy[inverse]]
        sigma = max(1.4826 * float(np.median(spread)), 0.025 * spacing)
        floor_cells = busy & (median <= np.percentile(median[busy], 5) + 2.0 * sigma)
        core = floor_cells[inverse] & (np.abs(height - median[inverse]) < 3.0 * sigma)
        if core.sum() < 3:
            break
        mean = points[core].mean(0)
        centred = points[core] - mean
        if upright is not None:  # no spread along it: the least of the other two axes is the normal
            centred = centred - np.outer(centred @ upright, upright)
        fitted = np.linalg.svd(centred, full_matrices=False)[2][-1 if upright is None else -2]
        normal = fitted if fitted @ normal >= 0 else -fitted
        offset = float(normal @ mean)
        # The noise of the floor's own points (the cells' spread also holds rug edges and feet).
        distance = points[core] @ normal - offset
        sigma = max(1.4826 * float(np.median(np.abs(distance - np.median(distance)))), 0.025 * spacing)
    return normal, offset, max(1.5 * sigma, 0.05 * spacing)


def rug_pieces(
    points: np.ndarray,
    height: np.ndarray,
    facing: np.ndarray,
    spacing: float,
    min_extent: float = 0.25,
    max_height: float = 0.03,
    min_points: int = 30,
) -> np.ndarray:
    """Rugs and mats among the low points of a scene (those just above the floor's own layer).

    The up-``facing`` points are linked within 2.5 point spacings; a piece at least
    ``min_extent`` wide along both of its principal axes whose median height is at most
    ``max_height`` is a rug (the bottom face of a box floating 5 cm above the
    floor is not). The sides of furniture standing on the floor or on the rug face sideways and
    stay out; the floor's few noisy points above its layer are too sparse to link.

    Parameters
    ----------
    points : (N, 3) ndarray
        The low points.
    height : (N,) ndarray
        Their heights above the floor.
    facing : (N,) bool ndarray
        The points whose normal is near the floor's (within 37 degrees, say).
    spacing : float
    min_extent, max_height : float
        Smallest width and largest height of a rug (input units; 25 cm and 3 cm for metric scans).
    min_points : int

    Returns
    -------
    (N,) int ndarray
        Rug piece per point (0, 1, ...), -1 elsewhere.
    """
    labels = np.full(len(points), -1, dtype=int)
    if len(points) < min_points:
        return labels
    facing = np.flatnonzero(facing)
    pieces = components(points[facing], 2.5 * spacing, min_points)
    found = 0
    for k in range(pieces.max() + 1 if len(pieces) else 0):
        mine = facing[pieces == k]
        plan = points[mine] - points[mine].mean(0)
        axes = np.linalg.svd(plan[:: max(1, len(plan) // 5000)], full_matrices=False)[2][:2]
        along = plan @ axes.T
        widths = np.percentile(along, 98, axis=0) - np.percentile(along, 2, axis=0)
        if widths.min() >= min_extent and np.median(height[mine]) <= max_height:
            labels[mine] = found
            found += 1
    return labels


def joined_rugs(plan: np.ndarray, rugs: np.ndarray, above: np.ndarray, cell: float, covered: float = 0.8) -> np.ndarray:
    """Rug pieces that one rug makes, parted by what stands on it (a bed across it leaves two
    strips), joined into one.

    Two pieces are one rug when the box (in ``plan``) around both is covered, in a share
    ``covered`` of its ``cell``-wide cells, by them and by what stands above (``above``): the floor
    shows between two rugs, furniture between two strips of one.

    Parameters
    ----------
    plan : (N, 2) ndarray
        Plan coordinates of the scene's object points (input units).
    rugs : (N,) int ndarray
        Rug piece per point (-1 elsewhere).
    above : (N,) bool ndarray
        Points above the low band.
    cell : float
        Input units.
    covered : float

    Returns
    -------
    (N,) int ndarray
        Rug per point, renumbered.
    """
    rugs = rugs.copy()
    grid = np.floor(plan / cell).astype(int)
    joined = True
    while joined:
        joined = False
        values = [int(v) for v in np.unique(rugs[rugs >= 0])]
        pairs = [(a, b) for i, a in enumerate(values) for b in values[i + 1 :]]
        for a, b in pairs:
            pair = np.isin(rugs, (a, b))
            lo, hi = grid[pair].min(0), grid[pair].max(0)
            inside = (grid >= lo).all(1) & (grid <= hi).all(1) & (pair | above)
            cells = np.unique(grid[inside], axis=0)
            if len(cells) >= covered * np.prod(hi - lo + 1):
                rugs[rugs == b] = a
                joined = True
                break
    return renumbered(rugs) if len(rugs) else rugs


def attach(points: np.ndarray, labels: np.ndarray, loose: np.ndarray, radius: float, rounds: int = 50) -> np.ndarray:
    """Labels with the ``loose`` points given to the labelled point nearest to them, within
    ``radius``, one step at a time (a box's lowest centimetres to the box above them).

    A loose point takes a label only from a labelled point, never links two labels: points that
    would bridge two objects (a rug's edge between two sofas' feet) go to one of them.

    Parameters
    ----------
    points : (N, 3) ndarray
    labels : (N,) int ndarray
        -1 where unlabelled; not modified.
    loose : (N,) bool ndarray
        The points that may be given a label.
    radius : float
    rounds : int
        Most steps.

    Returns
    -------
    (N,) int ndarray
    """
    from scipy.spatial import cKDTree

    labels = labels.copy()
    for _ in range(rounds):
        source = np.flatnonzero(labels >= 0)
        waiting = np.flatnonzero(loose & (labels < 0))
        if len(source) == 0 or len(waiting) == 0:
            break
        distance, nearest = cKDTree(points[source]).query(points[waiting], distance_upper_bound=radius)
        near = distance < np.inf
        if not near.any():
            break
        labels[waiting[near]] = labels[source[nearest[near]]]
    return labels


def split_resting(
    points: np.ndarray,
    labels: np.ndarray,
    spacing: float,
    up: Sequence[float] | np.ndarray,
    min_points: int = 30,
    min_height: float = 0.02,
    min_width: float = 0.05,
    margin: float = 0.5,
    max_share: float = 0.7,
) -> np.ndarray:
    """Split off what rests on a horizontal top of another object (a lamp on a nightstand, books
    on a shelf, a monitor on a desk, a kettle on a worktop).

    In each cluster, every level where many points face up is a candidate top, and each connected
    top at that level (a shelf, a nightstand's top) a support. What stands on it is looked for over
    it only: among the points more than ``min_height`` above it and inside its plan box, ``margin``
    point spacings in from its edges (so that a bookshelf's sides and back, beside and behind a
    shelf, are not over it, and books 2 cm from them are). A connected piece of those rests on the
    top when its base (its lowest 5 cm, or lowest tenth) lies over the top's outline, it is at least
    ``min_width`` wide both ways in plan (a chair's back, flush with its seat's rear edge, shows
    only its front face over the seat) and covers at most ``max_share`` of the top's box (a board
    above a shelf covers it all). The piece becomes an object, with the cluster's points above the
    top within a spacing of it (its edges outside the box, a lamp shade's overhang).

    A top that is an interior board of a frame (a bookshelf's shelf: at least ``2 min_width`` wide,
    its underside showing just below it, another board above that covers it) is its whole connected
    slab at its level, not only its points that face up: what rests on it hides it, to its very end
    (books against the bookshelf's side). On it, what goes on below the board (the frame's sides and
    back: columns with points spread over ``2 min_height`` of the ``7 min_height`` under it) is not
    over it, nor what reaches the next board up. A sofa's seat or a bed's mattress, that cushions
    and pillows lean on, has no board above it.

    Parameters
    ----------
    points : (N, 3) ndarray
    labels : (N,) int ndarray
        Cluster ids (-1: not an object point); not modified.
    spacing : float
    up : (3,) sequence
    min_points : int
    min_height, min_width : float
        Input units (2 cm and 5 cm for metric scans).
    margin : float
        Point spacings.
    max_share : float

    Returns
    -------
    (N,) int ndarray
        New ids (renumbered by decreasing size).
    """
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    labels = labels.copy()
    queue = [int(v) for v in np.unique(labels[labels >= 0])]
    fresh = int(labels.max()) + 1 if queue else 0
    sizes = (min_height, min_width, margin * spacing, max_share)
    while queue:
        value = queue.pop()
        members = np.flatnonzero(labels == value)
        if len(members) < 2 * min_points:
            continue
        piece = _resting_piece(points[members], spacing, up, min_points, *sizes)
        if piece is not None:
            labels[members[piece]] = fresh
            queue += [value, fresh]
            fresh += 1
    return renumbered(labels)


def _top_levels(height, facing, min_points, bin_size):
    """Heights of the levels where at least ``min_points`` up-facing points lie, busiest first."""
    counts, edges = np.histogram(height[facing], bins=max(1, int(np.ptp(height) / bin_size) + 1))
    order = [k for k in np.argsort(-counts, kind="stable") if counts[k] >= min_points]
    return [0.5 * (edges[k] + edges[k + 1]) for k in order]


def _tops(points, plan, slab, facing, spacing, min_points):
    """The connected tops in a ``slab`` (M,) bool of the points at one level: (index array of its
    up-``facing`` points, index array of the whole connected slab) each, with at least
    ``min_points`` of the first. The whole slab is linked, not only the points facing up: next to
    what stands on a top they face askew."""
    rows = np.flatnonzero(slab)
    pieces = components(points[rows], 2.5 * spacing)
    found = []
    for k in range(pieces.max() + 1 if len(pieces) else 0):
        mine = rows[(pieces == k) & facing[rows]]
        if len(mine) >= min_points:
            found.append((mine, rows[pieces == k]))
    return found


def _outline(plan):
    """(Delaunay outline, plan box (2, 2)) of points ``plan`` (K, 2); None when they lie on a line."""
    from scipy.spatial import Delaunay, QhullError

    try:
        return Delaunay(plan), np.stack([plan.min(0), plan.max(0)])
    except QhullError:
        return None


def _extents(plan):
    """2-98 % extents (2,) of points ``plan`` (K, 2) along their principal axes."""
    centred = plan - plan.mean(0)
    along = centred @ np.linalg.svd(centred[:: max(1, len(centred) // 2000)], full_matrices=False)[2].T
    return np.percentile(along, 98, axis=0) - np.percentile(along, 2, axis=0)


def _is_board(plan, height, facing, top, level, min_height, min_width, spacing):
    """Whether the top (its up-``facing`` points ``top``) at ``level`` is a board: at least
    ``2 min_width`` wide both ways (something rests on it) and its underside shows ``min_height / 2``
    to ``3 min_height`` below it under most of it (a shelf, a table's top), not the top of a solid
    block (a mattress, a seat, a cabinet) nor the rim of a bed's frame round its mattress."""
    from scipy.spatial import cKDTree

    under = facing & (height < level - 0.5 * min_height) & (height > level - 3.0 * min_height)
    if under.sum() < 3 or _extents(plan[top]).min() < 2.0 * min_width:
        return False
    near = cKDTree(plan[under]).query(plan[top], distance_upper_bound=1.5 * spacing)[0] < np.inf
    return bool(np.mean(near) > 0.5)


def _upper_face(points, plan, height, facing, top, slab, level, min_height, spacing):
    """(height, outline points) of the top (its up-``facing`` points ``top``, its slab ``slab``) at
    ``level`` that things rest on: its own height and slab, or, when up-facing points
    ``min_height / 2`` to ``2 min_height`` above cover most of it, their height, and the slab with
    those of them linked to it: ``level`` is then the underside of a board (a wall shelf's, whose
    upper face a scanner below sees only at a glance, parts of its underside too)."""
    from scipy.spatial import cKDTree

    lid = np.flatnonzero(facing & (height > level + 0.5 * min_height) & (height < level + 2.0 * min_height))
    if len(lid) < 3:
        return level, slab
    distance, nearest = cKDTree(plan[lid]).query(plan[top], distance_upper_bound=1.5 * spacing)
    covered = distance < np.inf
    if np.mean(covered) <= 0.5:
        return level, slab
    board = np.union1d(slab, lid)
    pieces = components(points[board], 2.5 * spacing)
    linked = board[np.isin(pieces, pieces[np.isin(board, slab)])]
    return float(np.median(height[lid[nearest[covered]]])), linked


def _next_board(plan, height, facing, top, levels, level, min_height, spacing):
    """The height (``2 min_height`` under the lowest of the ``levels`` more than ``2 min_height``
    above ``level``) of the next board up that covers most of the top (its up-``facing`` points
    ``top``): a bookshelf's next shelf; infinity when there is none."""
    from scipy.spatial import cKDTree

    for above in sorted(v for v in levels if v > level + 2.0 * min_height):
        lid = facing & (np.abs(height - above) < 1.5 * min_height)
        if lid.sum() < 3:
            continue
        if np.mean(cKDTree(plan[lid]).query(plan[top], distance_upper_bound=1.5 * spacing)[0] < np.inf) > 0.5:
            return above - 2.0 * min_height
    return np.inf


def _resting_piece(points, spacing, up, min_points, min_height, min_width, margin, max_share, bin_size=0.01):
    """(M,) bool mask of a piece of ``points`` resting on one of its tops, or None."""
    from scipy.spatial import cKDTree

    height = points @ up
    upward = np.abs(point_normals(points) @ up)
    facing = upward > 0.95
    if facing.sum() < min_points:
        return None
    plan = points @ upright_frame(points, up)[:, :2]
    levels = _top_levels(height, facing, min_points, bin_size)
    for level in levels:
        if np.sum(height > level + min_height) < min_points:
            continue
        for top, slab in _tops(points, plan, np.abs(height - level) < 1.5 * bin_size, facing, spacing, min_points):
            # What rests on a board rests on its upper face, not its underside.
            surface, outline = _upper_face(points, plan, height, facing, top, slab, level, min_height, spacing)
            raised = height > surface + min_height
            # A board of a frame (a bookshelf's shelf, not a sofa's seat or a bed's mattress that
            # cushions lean on) has its underside just below it and another board above it: what
            # rests on it lies below that (a ceiling on every top splits the shipped scan's sofa).
            ceiling = np.inf
            if _is_board(plan, height, facing, top, surface, min_height, min_width, spacing):
                ceiling = _next_board(plan, height, facing, top, levels, surface, min_height, spacing)
            board = bool(np.isfinite(ceiling))
            # A board is the whole connected slab at its level, not only its points facing up:
            # under what stands on it they are missing, and at its edges they face askew. Its
            # frame bounds it: its box, with the frame's walls between it and the next board, is
            # its outline (the slab's hull, sampled sparsely round what hides it, is not; what
            # stands against the frame's side may hide the board's end from the slab).
            if board:
                through = _through(plan, height, upward < 0.5, surface, ceiling, min_height, spacing)
                walls = np.flatnonzero(through & (height > surface) & (height < ceiling))
                box = plan[np.concatenate([slab, walls])]
                lo, hi = box.min(0), box.max(0)
                free = raised & ~through & (height < ceiling)
            else:  # a board seen from below: its outline is its slab's, edges and all
                shape = _outline(plan[outline] if surface > level else plan[top])
                if shape is None:
                    continue
                lo, hi = shape[1]
                free, through = raised, np.zeros(len(points), bool)
            over = np.flatnonzero(free & (plan > lo + margin).all(1) & (plan < hi - margin).all(1))
            groups = components(points[over], 2.5 * spacing, min_points)
            for g in range(groups.max() + 1 if len(groups) else 0):
                mine = over[groups == g]
                # Its base: what stands on the top (a lamp's foot, not its shade; the shade alone
                # where the thin stem was missed).
                cut = max(height[mine].min() + 0.05, np.percentile(height[mine], 10))
                base = mine[height[mine] <= cut]
                # Over the top itself (inside its outline), not beside it within its box (a chair's
                # back by a turned table); the top's points are missing under what stands on it.
                if len(base) < 5:
                    continue
                if not board and np.mean(shape[0].find_simplex(plan[base]) >= 0) < 0.9:
                    continue
                extent = np.ptp(plan[mine], 0)
                if extent.min() >= min_width and np.prod(extent) <= max_share * np.prod(hi - lo):
                    # With its foot: its sides' lowest points, under the raised ones (not the top's).
                    foot = (height > surface + 0.25 * min_height) & (upward < 0.5)
                    return _with_edges(points, mine, free | (foot & ~through), spacing, cKDTree)
    return None


def _through(plan, height, sideways, level, ceiling, min_height, spacing, reach=0.75):
    """(M,) bool: the walls of a frame round a board at ``level`` (a bookshelf's sides and back):
    points within 3/4 of a spacing in plan of sideways-facing points (``sideways`` (M,) bool) that spread
    over at least ``2 min_height`` of the ``7 min_height`` below the board (half the room there is,
    down to the lowest point, over a board a hand above the floor), or over ``reach`` of the room
    from the board up to the next board (``ceiling``). Not the board's own underside or edge, a few
    centimetres tall, nor stray floor points under a bottom board (they face up), nor what stands
    on the board, clear of the next board."""
    room = level - float(height.min())
    need = min(2.0 * min_height, 0.5 * (room - 0.5 * min_height))
    below = sideways & (height < level - 0.5 * min_height) & (height > level - 7.0 * min_height)
    near = 0.75 * spacing  # a wall's own points, not what stands a spacing from it
    walls = _spread(plan, height, below, near) >= need if need > 0 else np.zeros(len(plan), bool)
    between = sideways & (height > level + 0.5 * min_height) & (height < ceiling)
    return walls | (_spread(plan, height, between, near) >= reach * (ceiling - level - 0.5 * min_height))


def _spread(plan, height, chosen, radius):
    """(M,) spread of the heights of the ``chosen`` (M,) bool points within ``radius`` in ``plan``
    of each point (-inf where there are none)."""
    from scipy.spatial import cKDTree

    rows = np.flatnonzero(chosen)
    low, high = np.full(len(plan), np.inf), np.full(len(plan), -np.inf)
    if len(rows):
        pairs = cKDTree(plan).sparse_distance_matrix(cKDTree(plan[rows]), radius, output_type="ndarray")
        np.minimum.at(low, pairs["i"], height[rows][pairs["j"]])
        np.maximum.at(high, pairs["i"], height[rows][pairs["j"]])
    return np.where(np.isfinite(low), high - low, -np.inf)


def _with_edges(points, mine, raised, spacing, tree):
    """Mask (M,) of the points ``mine`` and of the ``raised`` points within a spacing of them."""
    piece = np.zeros(len(points), bool)
    piece[mine] = True
    near = np.flatnonzero(raised & ~piece)
    if len(near):
        piece[near[tree(points[mine]).query(points[near], distance_upper_bound=spacing)[0] < np.inf]] = True
    return piece


def split_gaps(
    points: np.ndarray,
    labels: np.ndarray,
    spacing: float,
    up: Sequence[float] | np.ndarray,
    link: float = 2.5,
    min_width: float = 0.25,
    min_points: int = 30,
) -> np.ndarray:
    """Split clusters that a gap parts at a shorter link (``link`` point spacings): a chair tucked
    under a table, its seat a hand below the tabletop and its legs clear of the table's.

    DBSCAN's radius (4 spacings) bridges gaps of 8 cm. Each cluster is relinked at ``link``
    spacings; the pieces at least ``min_width`` wide both ways in plan (input units, 25 cm for
    metric scans: a seat, not a leg or a lamp's shade parted from its foot) and of ``min_points``
    points become objects when there are two or more, the smaller pieces join the big piece
    nearest to them.

    Parameters
    ----------
    points : (N, 3) ndarray
    labels : (N,) int ndarray
        Cluster ids (-1: not an object point); not modified.
    spacing : float
    up : (3,) sequence
    link : float
    min_width : float
    min_points : int

    Returns
    -------
    (N,) int ndarray
        New ids (renumbered by decreasing size).
    """
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    labels = labels.copy()
    fresh = int(labels.max()) + 1 if len(labels) else 0
    for value in [int(v) for v in np.unique(labels[labels >= 0])]:
        members = np.flatnonzero(labels == value)
        pieces = components(points[members], link * spacing)
        plan = points[members] @ upright_frame(points[members], up)[:, :2]
        big = [
            k
            for k in range(pieces.max() + 1)
            if (pieces == k).sum() >= min_points and np.ptp(plan[pieces == k], 0).min() >= min_width
        ]
        if len(big) < 2:
            continue
        parted = np.where(np.isin(pieces, big), pieces, -1)
        parted = attach(points[members], parted, parted < 0, np.inf, rounds=1)
        for k in big[1:]:
            labels[members[parted == k]] = fresh
            fresh += 1
    return renumbered(labels)
