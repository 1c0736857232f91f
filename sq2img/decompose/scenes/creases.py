"""Splitting a cluster of touching objects at its concave creases, then merging the parts back.

Objects that stand side by side (a bed and its nightstands, a desk and a filing cabinet, a ball
against a bed) touch, so density clustering keeps them as one cluster; but where two solids meet,
their surfaces form a concave crease. In the spirit of LCCP (locally convex connected patches,
Stein et al., CVPR 2014): the cluster is cut into supervoxels (voxel cells of a few point spacings,
each with its centroid and a normal), neighbouring supervoxels are joined where the surface between
them is smooth and flat or convex and cut where it is concave (:func:`convex_edges`), and the
connected patches are the pieces. Normals are oriented out of the solid by rays through an
occupancy grid (:func:`orient_normals`): outside a surface some reach the open room, inside a
closed solid none do. A face enclosed on both sides (where two objects touch, a sample the scan
holds between them) joins nothing and goes to the nearest open patch (:func:`patches`).

Concave creases also separate the parts of one object (a bed's mattress and headboard, a sofa's
back, a chair's legs), so the patches are merged back (:func:`merge_patches`): a piece stays an
object of its own only while it stands on the floor on a footprint of its own (a nightstand, a
filing cabinet, a ball: :class:`CreaseOptions`); everything else joins a neighbour, smallest first,
until it grows into such an object (a desk's top and its legs) or has no neighbour left: the
neighbour it shares the longest crease with. A piece that stands on legs apart (a desk's top on the
two legs a scan shows, its edge against a filing cabinet's side) joins no object of its own that it
merely stands beside, only one it lies over or under across the floor or whose top is level with
its own (a slice of a table's top), or one standing on no footprint of its own (a chair's back half
on its other two legs); with none, it is an object of its own. Last, a flat thing hung on a wall
(a mirror over a sink cabinet, :func:`hung`) that joined nothing stays an object of its own.
Identical units in a row (kitchen cabinets of one height and depth) meet in one plane with no
crease, and stay one object.

Resolutions are in point spacings; object sizes in the input's units (metres for metric scans).
"""

import heapq
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sq2img.errors import Sq2imgError
from sq2img.limits import check_positive

# The 13 half of the 26 voxel neighbours: each adjacency found once.
_HALF_NEIGHBOURS = np.array(
    [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) > (0, 0, 0)]
)


@dataclass(frozen=True)
class CreaseOptions:
    """Settings of :func:`split_at_creases`.

    Attributes
    ----------
    voxel : float
        Supervoxel edge, in point spacings.
    normal_neighbours : int
        Points (nearest to a supervoxel's centroid) its normal is fitted to.
    free_cell : float
        Cell of the occupancy grid that orients the normals, in point spacings.
    seal : float
        Radius about each point that is solid in that grid (closes the sampling's holes), in
        point spacings.
    smooth_degrees : float
        Neighbours whose normals differ by less are joined if they lie in one plane (not a step).
    step : float
        Largest offset along the normal between two such neighbours, as a share of their distance.
    convex_margin : float
        A joint is convex when ``(n_i - n_j) . (c_i - c_j) / |c_i - c_j|`` exceeds this share of
        ``|n_i - n_j|``; otherwise (concave, or too close to call) it is cut.
    floor_band : float
        Height above the floor (input units) of what an object stands on the floor with.
    footprint : float
        Smallest extent (input units, 2-98 %) both ways across the floor of an object, and of its
        points within ``floor_band`` unless these are one unbroken line (see :func:`_footing`).
    height : float
        Smallest height (input units, 2-98 %) of an object.
    min_points : int
        Fewest points of an object.
    inside : float
        An object with this share of its points within a larger neighbour's outline across the
        floor is a part of it, and a piece with this share within a neighbour's outline (or the
        neighbour's within its own) lies over or under it (see :func:`merge_patches`).
    level : float
        Largest difference (input units) between the 90th percentile heights of two pieces whose
        tops are level (slices of one top).
    wall_reach : float
        A piece within this many point spacings of a wall hangs on it (see :func:`hung`).
    """

    voxel: float = 2.5
    normal_neighbours: int = 10
    free_cell: float = 1.5
    seal: float = 4.0
    smooth_degrees: float = 10.0
    step: float = 0.35
    convex_margin: float = 0.2
    floor_band: float = 0.15
    footprint: float = 0.15
    height: float = 0.15
    min_points: int = 60
    inside: float = 0.5
    level: float = 0.01
    wall_reach: float = 3.0

    def __post_init__(self) -> None:
        check_positive(self, ("voxel", "free_cell", "floor_band", "footprint", "height"))
        if self.normal_neighbours < 3:
            raise Sq2imgError(f"CreaseOptions: normal_neighbours={self.normal_neighbours}: needs at least 3")
        if not 0 < self.smooth_degrees < 90:
            raise Sq2imgError(f"CreaseOptions: smooth_degrees={self.smooth_degrees}: must be in (0, 90)")


def supervoxels(points: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voxel cells of ``size`` (input units) holding points, and each point's cell.

    Parameters
    ----------
    points : (N, 3) ndarray
    size : float

    Returns
    -------
    cell_of : (N,) int ndarray
        Index of each point's supervoxel.
    keys : (V, 3) int ndarray
        Integer grid coordinates of each supervoxel.
    centroids : (V, 3) ndarray
        Mean of each supervoxel's points.
    """
    grid = np.floor(points / size).astype(np.int64)
    keys, cell_of = np.unique(grid, axis=0, return_inverse=True)
    cell_of = cell_of.ravel()
    counts = np.bincount(cell_of, minlength=len(keys)).astype(np.float64)
    centroids = np.stack([np.bincount(cell_of, points[:, d], len(keys)) for d in range(3)], 1) / counts[:, None]
    return cell_of, keys, centroids


def voxel_adjacency(keys: np.ndarray) -> np.ndarray:
    """Pairs (E, 2) of supervoxels whose cells ``keys`` (V, 3) touch (26-neighbourhood), ``i < j``."""
    if len(keys) < 2:
        return np.zeros((0, 2), np.int64)
    low = keys.min(0) - 1
    span = keys.max(0) - low + 2
    code = _encode(keys - low, span)
    order = np.argsort(code)
    edges = []
    for offset in _HALF_NEIGHBOURS:
        other = _encode(keys - low + offset, span)
        at = np.clip(np.searchsorted(code, other, sorter=order), 0, len(code) - 1)
        found = code[order[at]] == other
        edges.append(np.c_[np.flatnonzero(found), order[at[found]]])
    pairs = np.concatenate(edges)
    return np.sort(pairs, axis=1)


def _encode(keys, span):
    return (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]


def fitted_normals(points: np.ndarray, centroids: np.ndarray, neighbours: int) -> np.ndarray:
    """Unit normals (V, 3), unoriented: the least-variance axis of the ``neighbours`` points of
    ``points`` (N, 3) nearest to each of ``centroids`` (V, 3)."""
    from scipy.spatial import cKDTree

    k = min(neighbours, len(points))
    _, near = cKDTree(points).query(centroids, k=k)
    near = near.reshape(len(centroids), k)
    local = points[near] - points[near].mean(1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("vki,vkj->vij", local, local))
    return vectors[:, :, 0]


def blocked_cells(
    points: np.ndarray, cell: float, seal: float, half_spaces: np.ndarray | None = None, margin: float = 0.0
) -> tuple[np.ndarray, np.ndarray, float]:
    """Occupancy grid around ``points``: cells within ``seal`` of a point or outside the room.

    Sampled surfaces have gaps (a random sample of 700 points a square metre leaves holes of
    10 cm), so a cell is solid when a point lies within ``seal`` of it: the surface closed over its
    gaps. What lies outside the room (behind a wall, below the floor: ``half_spaces``) is solid too.

    Parameters
    ----------
    points : (N, 3) ndarray
    cell : float
        Cell edge (input units).
    seal : float
        Radius (input units) around each point that is solid.
    half_spaces : (K, 4) ndarray, optional
        Rows ``(nx, ny, nz, offset)``: the room is where ``n . x > offset`` for every row.
    margin : float
        Free space (input units) kept around the points' bounds.

    Returns
    -------
    blocked : (X, Y, Z) bool ndarray
    origin : (3,) ndarray
        Corner of cell (0, 0, 0).
    cell : float
        The cell edge used: ``cell``, or more where the grid would pass 20 million cells.
    """
    from scipy.ndimage import distance_transform_edt

    # At most about 20 million cells (a whole room at once): coarser cells for a larger cluster.
    cell = max(cell, float(np.prod(np.ptp(points, 0) + 2 * (margin + seal + cell)) / 2e7) ** (1 / 3))
    pad = margin + seal + cell
    origin = points.min(0) - pad
    shape = tuple(np.floor((points.max(0) + pad - origin) / cell).astype(int) + 1)
    empty = np.ones(shape, bool)
    empty[tuple(np.floor((points - origin) / cell).astype(int).T)] = False
    blocked = distance_transform_edt(empty) * cell <= seal
    if half_spaces is not None and len(half_spaces):
        axes = [origin[d] + cell * (np.arange(shape[d]) + 0.5) for d in range(3)]
        for nx, ny, nz, offset in np.asarray(half_spaces, np.float64):
            height = axes[0][:, None, None] * nx + axes[1][None, :, None] * ny + axes[2][None, None, :] * nz
            blocked |= height < offset + 0.5 * cell
    return blocked, origin, cell


def _directions(count: int) -> np.ndarray:
    """``count`` unit vectors (count, 3) spread evenly over the sphere (a Fibonacci lattice)."""
    k = np.arange(count) + 0.5
    z = 1 - 2 * k / count
    angle = np.pi * (1 + 5**0.5) * k
    r = np.sqrt(1 - z**2)
    return np.c_[r * np.cos(angle), r * np.sin(angle), z]


def orient_normals(
    centroids: np.ndarray,
    normals: np.ndarray,
    blocked: np.ndarray,
    origin: np.ndarray,
    cell: float,
    start: float,
    rays: int = 48,
    cone: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Normals (V, 3) turned to the side of each centroid that is open to the room.

    From each centroid, rays within a cone about ``+n`` and about ``-n`` (direction . n above
    ``cone``) march through ``blocked`` from ``start`` (input units: past the surface's own solid
    cells). Inside a closed solid every ray meets its far side or the floor or wall it stands on;
    outside, some leave the grid. The side more of whose rays leave is the outside; where as many
    leave, the side whose rays run farther.

    Returns
    -------
    normals : (V, 3) ndarray
    open_ : (V,) bool ndarray
        Whether any ray leaves: False for a surface enclosed on both sides (the faces of two
        objects that touch, a top under what stands on it), which no scanner would see.
    """
    directions = _directions(rays)
    shape = np.array(blocked.shape)
    # Solid cells come in layers 2 ``seal`` thick at least: strides of 1.5 cells step over none.
    steps = np.arange(start, cell * float(np.linalg.norm(shape)), 1.5 * cell)

    def openness(sign):
        escaped = np.zeros(len(centroids))
        run = np.zeros(len(centroids))
        weight = np.zeros(len(centroids))
        for d in directions:
            facing = sign * (normals @ d) > cone
            if not facing.any():
                continue
            index = np.floor((centroids[facing][:, None, :] + steps[None, :, None] * d - origin) / cell).astype(int)
            outside = np.any((index < 0) | (index >= shape), axis=2)
            index = np.clip(index, 0, shape - 1)
            stop = blocked[index[..., 0], index[..., 1], index[..., 2]] | outside
            first = np.argmax(stop, axis=1)
            escaped[facing] += outside[np.arange(len(first)), first]
            run[facing] += np.minimum(steps[first] - start, 1.0)
            weight[facing] += 1
        weight = np.maximum(weight, 1)
        return escaped / weight, run / weight

    ahead, behind = openness(1.0), openness(-1.0)
    flip = np.where(ahead[0] != behind[0], behind[0] > ahead[0], behind[1] > ahead[1])
    return np.where(flip[:, None], -normals, normals), (ahead[0] > 0) | (behind[0] > 0)


def convex_edges(
    centroids: np.ndarray,
    normals: np.ndarray,
    edges: np.ndarray,
    smooth_degrees: float,
    step: float,
    convex_margin: float,
    sanity_degrees: float = 60.0,
) -> np.ndarray:
    """Which edges (E, 2) between supervoxels join them: (E,) bool.

    Nearly parallel normals (within ``smooth_degrees``) join when the two centroids lie in one
    plane (offset along the mean normal at most ``step`` of their distance: not a step up onto a
    neighbour's top); other pairs join when their joint is convex: the normals turn away from each
    other, ``(n_i - n_j) . d > convex_margin |n_i - n_j|`` with ``d`` the unit offset ``c_i - c_j``
    (LCCP's test), and ``d`` is at least ``sanity_degrees`` off the line where the two planes meet
    (LCCP's sanity criterion). Concave joints, and those too close to call, are cut.
    """
    ni, nj = normals[edges[:, 0]], normals[edges[:, 1]]
    offset = centroids[edges[:, 0]] - centroids[edges[:, 1]]
    offset /= np.linalg.norm(offset, axis=1, keepdims=True) + 1e-12
    smooth = np.einsum("ij,ij->i", ni, nj) > np.cos(np.radians(smooth_degrees))
    mean = ni + nj
    mean /= np.linalg.norm(mean, axis=1, keepdims=True) + 1e-12
    flat = np.abs(np.einsum("ij,ij->i", offset, mean)) <= step
    turn = ni - nj
    convex = np.einsum("ij,ij->i", turn, offset) > convex_margin * np.linalg.norm(turn, axis=1)
    # LCCP's sanity criterion: along the line where the two planes meet (offset near n_i x n_j) the
    # test says nothing (two supervoxels side by side on one crease, or round a corner).
    line = np.cross(ni, nj)
    line /= np.linalg.norm(line, axis=1, keepdims=True) + 1e-12
    across = np.abs(np.einsum("ij,ij->i", offset, line)) < np.cos(np.radians(sanity_degrees))
    return np.where(smooth, flat, convex & across)


def patches(centroids: np.ndarray, edges: np.ndarray, joined: np.ndarray, open_: np.ndarray) -> np.ndarray:
    """Patch (V,) of each supervoxel: connected over the ``joined`` edges (E, 2) between open ones.

    A supervoxel that is not open (``open_`` (V,) bool: an enclosed face, see
    :func:`orient_normals`) takes the patch of the open one nearest to it along the adjacency graph
    (Euclidean steps between ``centroids`` (V, 3)); one that no open supervoxel reaches stays with
    the enclosed ones it touches.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components, dijkstra

    count = len(centroids)
    kept = edges[joined & open_[edges[:, 0]] & open_[edges[:, 1]]]
    graph = coo_matrix((np.ones(len(kept)), (kept[:, 0], kept[:, 1])), shape=(count, count))
    patch = connected_components(graph, directed=False)[1]
    sources = np.flatnonzero(open_)
    if len(sources) == count or len(sources) == 0:
        return patch if len(sources) else connected_components(_graph(centroids, edges, count), directed=False)[1]
    _, _, nearest = dijkstra(
        _graph(centroids, edges, count), directed=False, indices=sources, min_only=True, return_predecessors=True
    )
    reached = nearest >= 0
    patch[reached] = patch[nearest[reached]]
    if not reached.all():
        lonely = np.flatnonzero(~reached)
        inner = edges[np.isin(edges[:, 0], lonely) & np.isin(edges[:, 1], lonely)]
        own = connected_components(
            coo_matrix((np.ones(len(inner)), (inner[:, 0], inner[:, 1])), shape=(count, count)), directed=False
        )[1]
        patch[lonely] = patch.max() + 1 + own[lonely]
    return np.unique(patch, return_inverse=True)[1].ravel()


def _graph(centroids, edges, count):
    """The adjacency (sparse (V, V)) weighted by centroid distance."""
    from scipy.sparse import coo_matrix

    length = np.linalg.norm(centroids[edges[:, 0]] - centroids[edges[:, 1]], axis=1) + 1e-9
    return coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(count, count)).tocsr()


def _contacts(patch_of: np.ndarray, edges: np.ndarray, heights: np.ndarray, drop: float) -> np.ndarray:
    """Rows ``(a, b, edges, below)`` (C, 4), each pair of patches both ways: the supervoxel edges
    (E, 2) between patches ``a`` and ``b`` (``patch_of`` (V,)), and how many of them go down by more
    than ``drop`` from ``a`` to ``b`` (``heights`` (V,) of the supervoxels): ``a`` rests on ``b``."""
    pairs = patch_of[edges]
    between = pairs[:, 0] != pairs[:, 1]
    if not between.any():
        return np.zeros((0, 4), np.int64)
    rise = heights[edges[between, 1]] - heights[edges[between, 0]]
    directed = np.concatenate([pairs[between], pairs[between][:, ::-1]])
    below = np.concatenate([rise, -rise]) < -drop
    unique, inverse, counts = np.unique(directed, axis=0, return_inverse=True, return_counts=True)
    down = np.bincount(inverse.ravel(), below.astype(np.int64), len(unique)).astype(np.int64)
    return np.c_[unique, counts, down]


def _extents(plan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2-98 % extents (2,) of ``plan`` (M, 2) along its principal axes, and the coordinates (M, 2)."""
    centred = plan - plan.mean(0)
    axes = np.linalg.svd(centred[:: max(1, len(centred) // 2000)], full_matrices=False)[2]
    along = centred @ axes.T
    return np.percentile(along, 98, axis=0) - np.percentile(along, 2, axis=0), along


def _footing(plan: np.ndarray, heights: np.ndarray, floor: float, options: CreaseOptions) -> bool:
    """Whether points (plan (M, 2), heights (M,)) make an object of their own.

    Enough of them, tall enough, wide both ways across the floor, and standing on it: either what
    is within ``floor_band`` of the floor is wide both ways too (legs at the corners, the sides of
    a box) or it is one unbroken line at least half as long as the object (the front of a
    nightstand that scanners see only from the front and above), not a leg or two under a top.
    """
    low = heights - floor < options.floor_band
    if len(heights) < options.min_points or low.sum() < 5:
        return False
    bottom, top = np.percentile(heights, [2, 98])
    if top - bottom < options.height:
        return False
    extents, _ = _extents(plan)
    if extents.min() < options.footprint:
        return False
    foot, along = _extents(plan[low])
    if foot.min() >= options.footprint:
        return True
    if foot.max() < max(options.footprint, 0.5 * extents.max()):
        return False
    bins = _foot_bins(along, options.footprint)
    return bool(len(bins) >= 0.8 * (bins.max() + 1))


def _foot_bins(along: np.ndarray, footprint: float) -> np.ndarray:
    """The occupied bins (a third of ``footprint`` long) along the first axis of ``along`` (M, 2)."""
    return np.unique(np.floor((along[:, 0] - along[:, 0].min()) / footprint * 3).astype(int))


def _on_legs(plan: np.ndarray, heights: np.ndarray, floor: float, options: CreaseOptions) -> bool:
    """Whether points (plan (M, 2), heights (M,)) stand on legs apart: a group as tall and wide as
    an object whose points on the floor (within ``floor_band``) are feet at least ``footprint``
    apart (a desk's top on the two legs a scan shows), not one unbroken line."""
    low = heights - floor < options.floor_band
    if len(heights) < options.min_points or low.sum() < 5:
        return False
    if np.ptp(np.percentile(heights, [2, 98])) < options.height or _extents(plan)[0].min() < options.footprint:
        return False
    bins = _foot_bins(_extents(plan[low])[1], options.footprint)
    return bool(np.diff(bins).max(initial=0) > 3)


def merge_patches(
    patch_of: np.ndarray,
    contacts: np.ndarray,
    plan: np.ndarray,
    heights: np.ndarray,
    floor: float,
    options: CreaseOptions,
) -> tuple[np.ndarray, np.ndarray]:
    """Object (P,) of each of P patches: the patches merged back into objects.

    A group of patches is an object of its own when it stands on the floor on a footprint of its
    own (:class:`CreaseOptions` ``floor_band``, ``footprint``, ``height``, ``min_points``). Every
    other group, smallest first, joins the neighbour it shares the most edges with
    (``contacts``; an edge down onto the neighbour counts twice: a pillow rests on its mattress,
    not on the nightstand beside it), and is looked at again with its new size. A group that is
    no plate and stands on legs apart (:func:`_on_legs`: a desk's top beside a filing cabinet) joins
    only a neighbour that does not stand or that it lies over or under (``inside``) or is level
    with (``level``); with none, it is an object of its own. At last an object of its own with
    ``inside`` of its points within a larger neighbour's outline across the floor joins it.

    Parameters
    ----------
    patch_of : (N,) int ndarray
        Patch of each point, 0 .. P-1.
    contacts : (C, 4) int ndarray
        Rows ``(a, b, edges, below)``, each pair both ways: patches ``a`` and ``b`` meet across
        ``edges`` supervoxel edges, ``below`` of them going down from ``a`` to ``b``.
    plan : (N, 2) ndarray
        Each point's coordinates across the floor.
    heights : (N,) ndarray
        Each point's height (along up).
    floor : float
        The floor's height.
    options : CreaseOptions

    Returns
    -------
    group : (P,) int ndarray
        Object id of each patch (ids are patch ids of the groups' first members).
    standing : (P,) bool ndarray
        Whether its group stands on its own; one that does not has no neighbour left.
    """
    count = int(patch_of.max()) + 1 if len(patch_of) else 0
    free: set = set()  # groups on legs beside their neighbours, objects of their own
    members = {p: [p] for p in range(count)}
    points_of = {p: np.flatnonzero(patch_of == p) for p in range(count)}
    # near[g][h]: edges between groups g and h, and those of them going down from g to h.
    near: dict[int, dict[int, np.ndarray]] = {p: {} for p in range(count)}
    for a, b, edges, below in contacts:
        if a != b:
            near[a][b] = near[a].get(b, 0) + np.array([edges, below])

    def standing(g: int) -> bool:
        idx = points_of[g]
        return _footing(plan[idx], heights[idx], floor, options)

    def join(g: int, h: int) -> None:
        members[h] += members.pop(g)
        points_of[h] = np.concatenate([points_of[h], points_of.pop(g)])
        for k, c in near.pop(g).items():
            back = near[k].pop(g)
            if k != h:
                near[h][k] = near[h].get(k, 0) + c
                near[k][h] = near[k].get(h, 0) + back

    def plate(g: int) -> bool:
        return bool(_extents(plan[points_of[g]])[0].min() < options.footprint)

    def one_with(g: int, k: int) -> bool:
        mine, theirs = points_of[g], points_of[k]
        if abs(np.percentile(heights[mine], 90) - np.percentile(heights[theirs], 90)) <= options.level:
            return True
        return max(_within(plan[mine], plan[theirs]), _within(plan[theirs], plan[mine])) >= options.inside

    def join_best(g: int, among: dict) -> None:
        h = _best_neighbour(among, {k: standing(k) for k in among}, {k: len(points_of[k]) for k in among})
        join(g, h)
        if not standing(h):
            heapq.heappush(heap, (len(points_of[h]), h))

    heap = [(len(points_of[p]), p) for p in range(count) if not standing(p)]
    heapq.heapify(heap)
    while heap:
        size, g = heapq.heappop(heap)
        if g not in members or g in free or size != len(points_of[g]) or not near[g]:
            continue
        mine = near[g]
        if not plate(g) and _on_legs(plan[points_of[g]], heights[points_of[g]], floor, options):
            # On legs apart (a desk's top on the two legs a scan shows), it joins no object of its
            # own that it stands beside (a filing cabinet), only one it lies over or under or is
            # level with; the rest of its own object (a chair's back on the other two legs) stands
            # on no footprint of its own.
            mine = {k: c for k, c in near[g].items() if not standing(k) or one_with(g, k)}
            if not mine:
                free.add(g)
                continue
        join_best(g, mine)
    # An object of its own within another's outline across the floor is a part of it (a sofa's
    # seat blocks between its arms, a table's low shelf), not a nightstand beside a bed.
    inner = _enclosed(members, points_of, near, plan, options.inside)
    while inner is not None:
        join(*inner)
        inner = _enclosed(members, points_of, near, plan, options.inside)
    group = np.empty(count, np.int64)
    alone = np.zeros(count, bool)
    for g, ps in members.items():
        group[ps] = g
        alone[ps] = standing(g) or g in free
    return group, alone


def _within(mine: np.ndarray, theirs: np.ndarray) -> float:
    """Share of the points ``mine`` (M, 2) within the convex hull of ``theirs`` (K, 2); 0 when flat."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        planes = ConvexHull(theirs[:: max(1, len(theirs) // 2000)]).equations
    except (QhullError, ValueError):
        return 0.0
    return float(np.mean(np.all(mine @ planes[:, :2].T + planes[:, 2] <= 0, axis=1)))


def _enclosed(members: dict, points_of: dict, near: dict, plan: np.ndarray, share: float) -> tuple[int, int] | None:
    """A group and the larger neighbour whose outline across the floor (convex hull of ``plan``
    (N, 2) of its points) holds at least ``share`` of the group's points; None when none does."""
    from scipy.spatial import ConvexHull, QhullError

    for g in sorted(members, key=lambda k: len(points_of[k])):
        for h in near[g]:
            if len(points_of[h]) <= len(points_of[g]):
                continue
            outline = plan[points_of[h][:: max(1, len(points_of[h]) // 2000)]]
            try:
                planes = ConvexHull(outline).equations
            except QhullError:
                continue
            mine = plan[points_of[g]]
            if np.mean(np.all(mine @ planes[:, :2].T + planes[:, 2] <= 0, axis=1)) >= share:
                return g, h
    return None


def _best_neighbour(near: dict, standing: dict, sizes: dict) -> int:
    """The neighbour a group that does not stand joins, of ``near`` (neighbour -> edges, below).

    What rests on a neighbour belongs to it: an edge down onto it counts twice. The parts of one
    object meet each other before they meet the next object, so a neighbour that does not stand
    either (a mattress, for a pillow beside a nightstand) goes first if it shares half as much.
    """
    score = {k: int(c[0] + c[1]) for k, c in near.items()}
    best = max(score.values())
    return max(score, key=lambda k: (not standing[k] and 2 * score[k] >= best, score[k], sizes[k]))


def crease_patches(
    points: np.ndarray, spacing: float, half_spaces: np.ndarray | None, options: CreaseOptions
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Supervoxels of ``points`` (N, 3) and their locally convex patches (see :func:`split_at_creases`).

    Returns
    -------
    cell_of : (N,) int ndarray
        Supervoxel of each point.
    patch_of : (V,) int ndarray
        Patch of each supervoxel.
    centroids : (V, 3) ndarray
    edges : (E, 2) int ndarray
        Adjacent supervoxels.
    """
    cell_of, keys, centroids = supervoxels(points, options.voxel * spacing)
    edges = voxel_adjacency(keys)
    normals = fitted_normals(points, centroids, options.normal_neighbours)
    seal = options.seal * spacing
    blocked, origin, cell = blocked_cells(points, options.free_cell * spacing, seal, half_spaces)
    normals, open_ = orient_normals(centroids, normals, blocked, origin, cell, seal + cell)
    joined = convex_edges(centroids, normals, edges, options.smooth_degrees, options.step, options.convex_margin)
    patch_of_voxel = patches(centroids, edges, joined, open_)
    return cell_of, patch_of_voxel, centroids, edges


def split_at_creases(
    points: np.ndarray,
    spacing: float,
    up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
    floor: float | None = None,
    half_spaces: np.ndarray | None = None,
    options: CreaseOptions | None = None,
) -> np.ndarray:
    """Object ids (N,) of a cluster's points: split at its concave creases, merged back into objects.

    Parameters
    ----------
    points : (N, 3) ndarray
        One cluster (input units).
    spacing : float
        Point spacing of the scan.
    up : (3,) sequence
        Up direction.
    floor : float, optional
        Height (``up . x``) of the floor; default the cluster's lowest point.
    half_spaces : (K, 4) ndarray, optional
        The room (floor, walls) as rows ``(nx, ny, nz, offset)``, inside where ``n . x > offset``:
        what lies beyond is not open space (see :func:`blocked_cells`).
    options : CreaseOptions, optional

    Returns
    -------
    (N,) int ndarray
        0, 1, ... by decreasing size; all 0 when nothing splits off.
    """
    options = options or CreaseOptions()
    points = np.asarray(points, np.float64)
    if len(points) < 2 * options.min_points:
        return np.zeros(len(points), np.int64)
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    heights = points @ up
    floor = float(heights.min()) if floor is None else float(floor)
    across = np.linalg.svd(np.eye(3) - np.outer(up, up))[0][:, :2]
    cell_of, patch_of_voxel, centroids, edges = crease_patches(points, spacing, half_spaces, options)
    contacts = _contacts(patch_of_voxel, edges, centroids @ up, 0.5 * options.voxel * spacing)
    group, standing = merge_patches(patch_of_voxel[cell_of], contacts, points @ across, heights, floor, options)
    labels = group[patch_of_voxel[cell_of]]
    reach = options.wall_reach * spacing
    kept = standing[patch_of_voxel[cell_of]] | hung(points, labels, up, heights - floor, half_spaces, reach, options)
    labels = _fold(points, labels, kept)
    values, inverse, sizes = np.unique(labels, return_inverse=True, return_counts=True)
    rank = np.empty(len(values), np.int64)
    rank[np.argsort(-sizes, kind="stable")] = np.arange(len(values))
    return rank[inverse.ravel()]


def hung(
    points: np.ndarray,
    labels: np.ndarray,
    up: np.ndarray,
    heights: np.ndarray,
    half_spaces: np.ndarray | None,
    reach: float,
    options: CreaseOptions,
) -> np.ndarray:
    """(N,) bool: the points of the groups of ``labels`` (N,) that hang on a wall (a mirror over a sink).

    A group hangs when it is off the floor (``heights`` (N,) above it all over ``floor_band``),
    holds ``min_points`` points, lies within ``reach`` (input units) of a wall of ``half_spaces``
    (rows ``(nx, ny, nz, offset)`` whose normal is across ``up`` (3,)), is thinner than
    ``footprint`` out from that wall and at least ``footprint`` wide along it.
    """
    out = np.zeros(len(points), bool)
    if half_spaces is None:
        return out
    walls = [row for row in np.asarray(half_spaces, np.float64) if abs(row[:3] @ up) < 0.1]
    for g in np.unique(labels):
        mine = np.flatnonzero(labels == g)
        if len(mine) < options.min_points or np.percentile(heights[mine], 2) < options.floor_band:
            continue
        for row in walls:
            out_from = points[mine] @ row[:3] - row[3]
            along = points[mine] @ np.cross(up, row[:3])
            low, high = np.percentile(out_from, [2, 98])
            wide = np.ptp(np.percentile(along, [2, 98])) >= options.footprint
            if low <= reach and high - low < options.footprint and wide:
                out[mine] = True
                break
    return out


def _fold(points, labels, kept):
    """``labels`` (N,) with the points not ``kept`` (N,) bool given to the nearest kept point's group:
    what stands on nothing of its own and touches no neighbour (a lamp's shade over a gap) joins
    the object nearest to it, as density clustering had it. All 0 when nothing is kept."""
    from scipy.spatial import cKDTree

    if not kept.any():
        return np.zeros_like(labels)
    if kept.all():
        return labels
    labels = labels.copy()
    _, nearest = cKDTree(points[kept]).query(points[~kept])
    labels[~kept] = labels[kept][nearest]
    return labels


def split_clusters(
    points: np.ndarray,
    labels: np.ndarray,
    planes: Sequence,
    spacing: float,
    up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
    options: CreaseOptions | None = None,
) -> np.ndarray:
    """Instance ids (N,) of a scene with every cluster of ``labels`` split by :func:`split_at_creases`.

    Parameters
    ----------
    points : (N, 3) ndarray
        The whole scene.
    labels : (N,) int ndarray
        Cluster ids, -1 for the shell and noise (kept).
    planes : sequence of sq2img.decompose.scenes.segment.Plane
        The room's structural planes: the floor sets the height objects stand at, and the floor's
        and the walls' removed layers bound the open space.
    spacing : float
        Point spacing.
    up : (3,) sequence
    options : CreaseOptions, optional

    Returns
    -------
    (N,) int ndarray
        0, 1, ... by decreasing size, -1 where ``labels`` is.
    """
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    bounds = [
        (*plane.normal, plane.offset + float(np.percentile(points[plane.inliers] @ plane.normal - plane.offset, 98)))
        for plane in planes
        if plane.label in ("floor", "wall") and len(plane.inliers)
    ]
    floors = [plane.offset / float(plane.normal @ up) for plane in planes if plane.label == "floor"]
    out = np.full(len(labels), -1, np.int64)
    pieces = []
    for k in range(int(labels.max()) + 1 if len(labels) else 0):
        mine = np.flatnonzero(labels == k)
        if len(mine) == 0:
            continue
        split = split_at_creases(
            points[mine], spacing, up, floors[0] if floors else None, np.array(bounds) if bounds else None, options
        )
        pieces += [mine[split == j] for j in range(int(split.max()) + 1)]
    for rank, k in enumerate(np.argsort([-len(p) for p in pieces], kind="stable")):
        out[pieces[k]] = rank
    return out
