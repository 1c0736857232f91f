"""Splitting a scene cloud without instance labels into objects.

Large planes (floor, ceiling, walls) are found by RANSAC and set aside (:mod:`.shell` turns them
into boxes), then the remaining points are grouped by density with scikit-learn's DBSCAN.
Distances scale with the cloud's own point spacing; only the smallest extent of a structural plane
(``min_extent``, 1 by default) is absolute, in the input's units (metres).
"""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sq2img.decompose.scenes import support
from sq2img.decompose.scenes.boxparts import point_normals, upright_frame
from sq2img.decompose.scenes.creases import split_clusters
from sq2img.decompose.scenes.fragments import join_fragments

# The floor's band above its own layer, in point spacings: rugs and the lowest centimetres of furniture.
LOW_BAND = 2.0


def point_spacing(points: np.ndarray, sample: int = 2000, seed: int = 0) -> float:
    """Median distance from a point to its nearest neighbour (input units), on a subsample."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    pick = points if len(points) <= sample else points[rng.choice(len(points), sample, replace=False)]
    dist, _ = cKDTree(points).query(pick, k=2)
    spacing = float(np.median(dist[:, 1]))
    return spacing if spacing > 0 else float(np.ptp(points, 0).max() / max(len(points), 1) + 1e-12)


def ransac_plane(
    points: np.ndarray, threshold: float, iterations: int = 200, rng: np.random.Generator | None = None
) -> tuple[np.ndarray, float, np.ndarray]:
    """Best plane through ``points`` by RANSAC.

    Parameters
    ----------
    points : (N, 3) ndarray
    threshold : float
        Inlier distance (input units).
    iterations : int
    rng : numpy.random.Generator, optional

    Returns
    -------
    normal : (3,) ndarray
        Unit normal.
    offset : float
        Plane ``normal . x = offset``.
    inliers : (N,) bool ndarray
    """
    rng = rng or np.random.default_rng(0)
    best = (np.array([0.0, 0.0, 1.0]), 0.0, np.zeros(len(points), bool))
    if len(points) < 3:
        return best
    triples = rng.integers(0, len(points), size=(iterations, 3))
    a, b, c = points[triples[:, 0]], points[triples[:, 1]], points[triples[:, 2]]
    normals = np.cross(b - a, c - a)
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-12
    normals, a = normals[ok] / length[ok, None], a[ok]
    check = points if len(points) <= 20000 else points[rng.choice(len(points), 20000, replace=False)]
    counts = (np.abs(check @ normals.T - (normals * a).sum(1)) < threshold).sum(0)
    if counts.size == 0:
        return best
    k = int(counts.argmax())
    normal, offset = normals[k], float(normals[k] @ a[k])
    inliers = np.abs(points @ normal - offset) < threshold
    # Least-squares polish on the inliers for a plane that is not biased by the three samples.
    if inliers.sum() >= 3:
        centre = points[inliers].mean(0)
        _, _, vt = np.linalg.svd(points[inliers] - centre, full_matrices=False)
        normal = vt[-1]
        offset = float(normal @ centre)
        inliers = np.abs(points @ normal - offset) < threshold
    return normal, offset, inliers


def core_plane(members: np.ndarray, normal: np.ndarray, offset: float, rounds: int = 2) -> tuple[np.ndarray, float]:
    """The plane (unit normal (3,), offset) refitted by least squares to the ``members`` (M, 3)
    within 2 robust sigmas of the plane ``normal . x = offset``, ``rounds`` times.

    RANSAC's inlier band is a few point spacings wide, so it also holds what stands against a wall
    or lies on a floor (a headboard, a rug) and tilts or shifts the plane; the core does not.
    """
    for _ in range(rounds):
        distance = members @ normal - offset
        centre = np.median(distance)
        sigma = 1.4826 * np.median(np.abs(distance - centre)) + 1e-12
        core = members[np.abs(distance - centre) <= 2.0 * sigma]
        if len(core) < 3:
            break
        mean = core.mean(0)
        fitted = np.linalg.svd(core - mean, full_matrices=False)[2][-1]
        fitted = fitted if fitted @ normal >= 0 else -fitted
        normal, offset = fitted, float(fitted @ mean)
    return normal, offset


@dataclass
class Plane:
    """A structural plane of a scene cloud (floor, ceiling or wall).

    Attributes
    ----------
    label : str
        ``"floor"``, ``"ceiling"`` or ``"wall"``.
    normal : (3,) ndarray
        Unit normal, pointing into the room (up for the floor, down for the ceiling, towards the
        cloud's centre for a wall).
    offset : float
        The plane is ``normal . x = offset`` (input units).
    inliers : (M,) int ndarray
        Indices of its points in the cloud.
    """

    label: str
    normal: np.ndarray
    offset: float
    inliers: np.ndarray


def _in_plane_coordinates(points, normal):
    """Coordinates (M, 2) of ``points`` (M, 3) along the principal axes of their plane."""
    centred = points - points.mean(0)
    flat = centred - np.outer(centred @ normal, normal)
    _, _, vt = np.linalg.svd(flat[:: max(1, len(flat) // 5000)], full_matrices=False)
    return flat @ vt[:2].T


def _in_plane_extents(along):
    """2-98 % extents (2,) of in-plane coordinates (M, 2)."""
    return np.percentile(along, 98, axis=0) - np.percentile(along, 2, axis=0)


def _filled_share(along, cell):
    """Share of the cells (``cell`` wide) of the 2-98 % rectangle of ``along`` (M, 2) holding a point.

    A wall, even behind furniture, is a sheet that fills most of its rectangle; a RANSAC plane
    that slices through the fronts of a wardrobe, a table and a bookshelf is a few strips.
    """
    low, high = np.percentile(along, 2, axis=0), np.percentile(along, 98, axis=0)
    inside = np.all((along >= low) & (along <= high), axis=1)
    shape = np.maximum(np.ceil((high - low) / cell).astype(int), 1)
    cells = np.minimum(((along[inside] - low) / cell).astype(int), shape - 1)
    return len(np.unique(cells[:, 0] * shape[1] + cells[:, 1])) / float(shape.prod())


def remove_structure(
    points: np.ndarray,
    up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
    max_planes: int = 6,
    min_share: float = 0.03,
    min_extent: float = 1.0,
    max_behind: float = 0.1,
    min_filled: float = 0.4,
    spacing: float | None = None,
    reclaim: float | None = 3.0,
    seed: int = 0,
) -> tuple[np.ndarray, list[Plane]]:
    """Mask of points that do not belong to the floor, the ceiling or the walls, and those planes.

    A RANSAC plane counts as structure when it holds at least ``min_share`` of the points, spans at
    least ``min_extent`` (input units, 1 m for metric scans) along both of its in-plane axes, bounds
    the scene (at most ``max_behind`` of the points lie behind it, away from the room: a wardrobe's
    front is not a wall) and is either horizontal at the bottom of the scene (floor) or at its top
    (ceiling), or vertical (wall) and filling at least ``min_filled`` of its rectangle (not a slice
    through the fronts of a wardrobe, a table and a bookshelf). A plane that fails is set aside
    (its points stay object points) and the search goes on; it stops after ``max_planes`` planes
    or when no plane holds enough points.

    Parameters
    ----------
    points : (N, 3) ndarray
    up : (3,) sequence
        Up direction of the scene.
    max_planes : int
    min_share : float
        Minimum fraction of all points for a plane to be structure.
    max_behind : float
        Largest fraction of all points beyond the plane's back layer (farther than the inlier
        distance).
    min_extent : float
        Minimum in-plane extent (2-98 % of its inliers) on both axes, input units.
    min_filled : float
        Smallest share of the cells (a tenth of ``min_extent`` wide, at least 5 point spacings) of
        a wall's 2-98 % rectangle that hold an inlier.
    spacing : float, optional
        Point spacing (computed when omitted).
    reclaim : float or None
        Thickness of a structural plane's own layer in front of its plane, in thicknesses of its
        sheet (1.5 noise, :func:`sq2img.decompose.scenes.support.floor_layer`): 3 takes a wall's own
        points and a bookshelf's back panel 1 cm off it (4.5 noise of a 3 mm scan), not a mirror
        or a painting 2-3 cm proud of it. The layer's points are
        structure, a wall's inliers in front of it object points. ``None`` keeps RANSAC's plane
        and band.
    seed : int

    Returns
    -------
    keep : (N,) bool ndarray
    planes : list of Plane
        Every removed plane, in the order found.
    """
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    spacing = spacing or point_spacing(points)
    rng = np.random.default_rng(seed)
    keep = np.ones(len(points), bool)
    heights = points @ up
    low, high = np.percentile(heights, 2), np.percentile(heights, 98)
    extent = max(float(np.ptp(heights)), 1e-12)
    centre = points.mean(0)
    planes: list[Plane] = []
    searched = keep.copy()  # points RANSAC may still use: not in a plane tried so far
    for _ in range(2 * max_planes):
        rest = np.flatnonzero(searched)
        if len(rest) < 10 or len(planes) >= max_planes:
            break
        normal, offset, inliers = ransac_plane(points[rest], 2.0 * spacing, rng=rng)
        members = rest[inliers]
        if len(members) < min_share * len(points):
            break
        searched[members] = False
        tilt = float(normal @ up)
        plane_height = float(np.median(heights[members]))
        if abs(tilt) > 0.95 and plane_height - low < 0.1 * extent:
            label, inward = "floor", up
        elif abs(tilt) > 0.95 and high - plane_height < 0.1 * extent:
            label, inward = "ceiling", -up
        elif abs(tilt) < 0.1:
            label, inward = "wall", centre - points[members].mean(0)
        else:
            continue
        if normal @ inward < 0:
            normal, offset = -normal, -offset
        same = [p for p in planes if p.label == label] if label != "wall" else []
        if same:
            # The rest of a (slightly tilted) floor or ceiling is structure, not a second box; a
            # table's shelf or a bed's top a few centimetres above the floor is not the floor.
            if np.median(np.abs(points[members] @ same[0].normal - same[0].offset)) < 2.0 * spacing:
                keep[members] = False
            continue
        # Behind the band's own layer, not RANSAC's plane: that leans to the headboard in front.
        # The layer is the back-most sheet of the band's cells, not the back of the band: a scan
        # from a few scanners also sees a wall's end face past an open side and its top edge, up
        # to a wall's thickness behind it, and a layer measured from those took half the wall's
        # own points out of it, leaned it (a few of them at one end) and left it in pieces.
        if reclaim is not None:
            upright = up if label == "wall" else None
            normal, offset, own = support.floor_layer(points[members], normal, offset, spacing, upright=upright)
            if label == "wall":
                # RANSAC's plane may cross the wall askew through what stands against it (a headboard,
                # paintings), its band holding only one end of the wall: band again about the sheet.
                band = keep & (np.abs(points @ normal - offset) < 2.0 * spacing)
                members = np.flatnonzero(band)
                normal, offset, own = support.floor_layer(points[members], normal, offset, spacing, upright=upright)
                searched[members] = False
        behind = np.mean(points @ normal - offset < -2.0 * spacing)
        along = _in_plane_coordinates(points[members], normal)
        if behind > max_behind or _in_plane_extents(along).min() < min_extent:
            continue
        if label == "wall" and not _is_wall(points[members], normal, planes, heights[members], high, extent):
            continue
        if label == "wall" and _filled_share(along, max(0.1 * min_extent, 5.0 * spacing)) < min_filled:
            continue  # the floor of a furnished room is mostly hidden; a wall is not
        if reclaim is not None:
            distance = points @ normal - offset
            layer = np.flatnonzero(keep & (distance > -2.0 * spacing) & (distance < reclaim * own))
            # A wall gives what stands in front of it back to the objects; a floor keeps its band
            # too (what lies a centimetre above it, a rug, would join the furniture on it).
            members = layer if label == "wall" else np.union1d(members, layer)
            searched[members] = False
        planes.append(Plane(label, normal, float(offset), members))
        keep[members] = False
    return keep, planes


def _is_wall(members, normal, planes, heights, top, extent):
    """Whether a vertical plane (its ``members`` (M, 3), their ``heights`` (M,)) is a wall: it
    reaches the top of the scene (``top``, its 98 % height, within a tenth of the scene's height
    ``extent``: the back of a bookshelf along an open side does not) and lies no closer than a tenth
    of ``extent`` in front of a wall found before and parallel to it (what stands against that
    wall, once the wall's own layer is gone: a headboard, paintings, a shelf's board)."""
    if top - np.percentile(heights, 98) > 0.1 * extent:
        return False
    for wall in planes:
        if wall.label == "wall" and wall.normal @ normal > 0.99:
            if 0.0 < np.median(members @ wall.normal) - wall.offset < 0.1 * extent:
                return False
    return True


def cluster(
    points: np.ndarray, spacing: float | None = None, eps_factor: float = 4.0, min_points: int = 30
) -> np.ndarray:
    """DBSCAN instance ids (-1 for noise) of object points.

    Parameters
    ----------
    points : (N, 3) ndarray
    spacing : float, optional
        Point spacing; ``eps = eps_factor * spacing``.
    eps_factor : float
    min_points : int
        Smallest cluster kept; smaller ones become noise.

    Returns
    -------
    (N,) int ndarray
    """
    from sklearn.cluster import DBSCAN

    if len(points) == 0:
        return np.zeros(0, int)
    spacing = spacing or point_spacing(points)
    labels = DBSCAN(eps=eps_factor * spacing, min_samples=5).fit_predict(points)
    values, counts = np.unique(labels[labels >= 0], return_counts=True)
    small = values[counts < min_points]
    labels[np.isin(labels, small)] = -1
    # Renumber by decreasing size so ids are stable and readable.
    values, counts = np.unique(labels[labels >= 0], return_counts=True)
    order = values[np.argsort(-counts)]
    remap = {int(v): k for k, v in enumerate(order)}
    return np.array([remap.get(int(v), -1) for v in labels], dtype=int)


def segment_scene(
    points: np.ndarray, up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0), min_points: int = 30, seed: int = 0
) -> tuple[np.ndarray, list[Plane]]:
    """Instance ids of a scene cloud: floor/walls and noise get -1, objects 0, 1, ...

    After the room shell (:func:`remove_structure`), the floor keeps only its own layer
    (:func:`sq2img.decompose.scenes.support.floor_layer`); the points of its band above that layer
    are low points. Rugs and mats among them become objects
    (:func:`sq2img.decompose.scenes.support.rug_pieces`), the points above the band are clustered
    by DBSCAN (:func:`cluster`) and the other low points go to the object above or beside them
    (:func:`sq2img.decompose.scenes.support.attach`), so that the lowest centimetres of furniture
    stay with it and never join two objects; the clusters are relinked across gaps
    (:func:`sq2img.decompose.scenes.support.split_gaps`: a chair tucked under a table) and split at
    concave creases (:func:`sq2img.decompose.scenes.creases.split_clusters`: objects side by side).
    Last, what rests on a top of a cluster is split off
    (:func:`sq2img.decompose.scenes.support.split_resting`: a lamp on a nightstand), and the
    fragments all this leaves are joined to their objects
    (:func:`sq2img.decompose.scenes.fragments.join_fragments`: rug scraps, slices of a top).

    Parameters
    ----------
    points : (N, 3) ndarray
    up : (3,) sequence
    min_points : int
    seed : int

    Returns
    -------
    labels : (N,) int ndarray
    planes : list of Plane
        Removed structural planes (see :func:`remove_structure`); the floor's inliers are its own
        layer.
    """
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    spacing = point_spacing(points, seed=seed)
    keep, planes = remove_structure(points, up=up, spacing=spacing, seed=seed)
    labels = np.full(len(points), -1, dtype=int)
    low, upward = np.zeros(len(points), bool), np.zeros(len(points), bool)
    floors = [k for k, p in enumerate(planes) if p.label == "floor"]
    if floors:
        floor = planes[floors[0]]
        normal, offset, thickness = support.floor_layer(points[floor.inliers], floor.normal, floor.offset, spacing)
        height = points @ normal - offset
        own = floor.inliers[height[floor.inliers] < thickness]
        planes[floors[0]] = Plane("floor", normal, offset, own)
        keep[np.setdiff1d(floor.inliers, own)] = True
        low = keep & (height < thickness + LOW_BAND * spacing)
        # Normals from all the object points: a sofa's side just above a rug is a side.
        objects = np.flatnonzero(keep)
        if len(objects) >= min_points:
            upward[objects] = np.abs(point_normals(points[objects]) @ normal) > 0.8
            labels = _rugs(points, keep, low, height, upward, own, spacing, up, min_points)
            planes[floors[0]] = Plane("floor", normal, offset, own[labels[own] < 0])
    high = keep & ~low
    count = int(labels.max()) + 1
    found = cluster(points[high], spacing=spacing, min_points=min_points)
    found = support.split_gaps(points[high], found, spacing, up, min_points=min_points)
    labels[high] = np.where(found >= 0, found + count, -1)
    # The low points that face sideways (the sides of what stands on the floor or a rug) go to what
    # is above them first: from the rug, they would climb those sides.
    side = low & ~upward
    above = support.attach(points, np.where(high, labels, -1), side, 2.0 * spacing)
    labels = np.where(side & (labels < 0), above, labels)
    labels = support.attach(points, labels, low, 2.0 * spacing)
    loose = np.flatnonzero(low & (labels < 0))
    found = cluster(points[loose], spacing=spacing, min_points=min_points)
    labels[loose] = np.where(found >= 0, found + int(labels.max()) + 1, -1)
    labels = split_clusters(points, support.renumbered(labels), planes, spacing, up)
    labels = support.split_resting(points, labels, spacing, up, min_points=min_points)
    return join_fragments(points, labels, planes, spacing, up)[0], planes


def _rugs(points, keep, low, height, upward, floor, spacing, up, min_points):
    """Rug ids (N,) (-1 elsewhere) of a cloud's ``low`` object points (see :func:`segment_scene`),
    with the ``floor`` layer's points among a rug's (no floor shows under a rug)."""
    rest = np.flatnonzero(low)
    rugs = support.rug_pieces(points[rest], height[rest], upward[rest], spacing, min_points=min_points)
    plan = points[keep] @ upright_frame(points[keep], up)[:, :2]
    labels = np.full(len(points), -1, dtype=int)
    labels[keep] = support.joined_rugs(plan, _on_keep(rugs, rest, keep), ~low[keep], cell=4.0 * spacing)
    near = np.zeros(len(points), bool)
    near[floor] = True
    return support.attach(points, labels, near, 1.5 * spacing, rounds=1)


def _on_keep(values, rows, keep):
    """``values`` (len(rows),) of the points ``rows`` spread over the points of ``keep`` (-1 elsewhere)."""
    spread = np.full(len(keep), -1, dtype=int)
    spread[rows] = values
    return spread[keep]
