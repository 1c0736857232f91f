"""Geometry of superquadrics: implicit function, radial distance, surface points, meshes, volume.

A superquadric has semi-axes ``scale = (a1, a2, a3) > 0`` and exponents ``(e1, e2)``: ``e1``
shapes the latitude (profile along z), ``e2`` the longitude (cross-section in xy). Its implicit
(inside–outside) function in the local frame is (Eq. 1 of the SuperDec paper)::

    F(x) = ((x/a1)^(2/e2) + (y/a2)^(2/e2))^(e2/e1) + (z/a3)^(2/e1)

F < 1 inside, F = 1 on the surface. A primitive is placed by ``world = R @ local + t``.

Every function broadcasts over leading dimensions, so one call handles many points and many
primitives. Powers are taken in log space so exponents down to 0.02 and scales from 1 mm to 10 m
give finite results everywhere, including the centre, the poles and the seam.
"""

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    import trimesh

_LOG_MAX = 700.0  # exp(700) is finite in float64; F is clipped there instead of overflowing


def signed_power(x: ArrayLike, p: ArrayLike) -> np.ndarray:
    """``sign(x) * |x| ** p``, exactly 0 at 0 for any ``p > 0``."""
    x = np.asarray(x, dtype=np.float64)
    return np.sign(x) * np.abs(x) ** p


def _log_inside_outside(points, scale, exponents):
    """log F(x) (see module docstring); ``-inf`` at the centre."""
    points = np.asarray(points, dtype=np.float64)
    scale = np.asarray(scale, dtype=np.float64)
    exponents = np.asarray(exponents, dtype=np.float64)
    e1, e2 = exponents[..., 0], exponents[..., 1]
    with np.errstate(divide="ignore"):
        log_ratio = np.log(np.abs(points)) - np.log(scale)
    xy = np.logaddexp(log_ratio[..., 0] * (2 / e2), log_ratio[..., 1] * (2 / e2)) * (e2 / e1)
    return np.logaddexp(xy, log_ratio[..., 2] * (2 / e1))


def inside_outside(points: ArrayLike, scale: ArrayLike, exponents: ArrayLike) -> np.ndarray:
    """Inside–outside function F of local points.

    Parameters
    ----------
    points : (..., 3) array_like
        Points in the primitive's local frame.
    scale : (..., 3) array_like
        Semi-axes, same units as ``points``.
    exponents : (..., 2) array_like
        ``(e1, e2)``.

    Returns
    -------
    (...) ndarray
        F, 0 at the centre, 1 on the surface, clipped to ``exp(700)`` far away.
    """
    return np.exp(np.minimum(_log_inside_outside(points, scale, exponents), _LOG_MAX))


def radial_distance(points: ArrayLike, scale: ArrayLike, exponents: ArrayLike) -> np.ndarray:
    """Radial distance ``|x| * |1 - F(x)^(-e1/2)|`` (Eq. 2 of the SuperDec paper).

    The distance from ``x`` to the surface along the ray from the centre through ``x``. Since F is
    homogeneous of degree ``2/e1``, ``|x| * F^(-e1/2)`` is the surface radius along that ray and is
    computed without forming F. At the centre, where the ray is undefined, the smallest semi-axis
    is returned (the distance to the nearest surface point along any axis).

    Parameters
    ----------
    points, scale, exponents : see :func:`inside_outside`.

    Returns
    -------
    (...) ndarray
        Non-negative distances in the units of ``points``.
    """
    points = np.asarray(points, dtype=np.float64)
    scale = np.asarray(scale, dtype=np.float64)
    e1 = np.asarray(exponents, dtype=np.float64)[..., 0]
    norm = np.linalg.norm(points, axis=-1)
    log_f = _log_inside_outside(points, scale, exponents)
    with np.errstate(divide="ignore", invalid="ignore"):
        surface_radius = np.exp(np.log(norm) - 0.5 * e1 * log_f)
    at_centre = norm == 0
    surface_radius = np.where(at_centre, 0.0, surface_radius)
    distance = np.abs(norm - surface_radius)
    return np.where(at_centre, np.min(np.broadcast_to(scale, distance.shape + (3,)), axis=-1), distance)


def to_local(points: ArrayLike, rotation: ArrayLike, translation: ArrayLike) -> np.ndarray:
    """World points into the local frames of many primitives.

    Parameters
    ----------
    points : (N, 3) array_like
        World points.
    rotation : (P, 3, 3) array_like
        Local-to-world rotations.
    translation : (P, 3) array_like
        Primitive centres in the world.

    Returns
    -------
    (P, N, 3) ndarray
        ``R^T (x - t)`` for every primitive and point.
    """
    points = np.asarray(points, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    offsets = points[None, :, :] - translation[:, None, :]
    return np.einsum("pnk,pkj->pnj", offsets, np.asarray(rotation, dtype=np.float64))


def surface_points(eta: ArrayLike, omega: ArrayLike, scale: ArrayLike, exponents: ArrayLike) -> np.ndarray:
    """Explicit form of the surface with signed powers.

    Parameters
    ----------
    eta : (...) array_like
        Latitude in ``[-pi/2, pi/2]``.
    omega : (...) array_like
        Longitude in ``[-pi, pi]``.
    scale : (..., 3) array_like
    exponents : (..., 2) array_like

    Returns
    -------
    (..., 3) ndarray
        Local points on the surface.
    """
    scale = np.asarray(scale, dtype=np.float64)
    exponents = np.asarray(exponents, dtype=np.float64)
    e1, e2 = exponents[..., 0], exponents[..., 1]
    ring = signed_power(np.cos(eta), e1)
    return np.stack(
        [
            scale[..., 0] * ring * signed_power(np.cos(omega), e2),
            scale[..., 1] * ring * signed_power(np.sin(omega), e2),
            scale[..., 2] * signed_power(np.sin(eta), e1),
        ],
        axis=-1,
    )


def _superellipse_points(phi, a, b, exponent):
    """Points ``(u, v)`` of the unit superellipse ``|u|^(2/e) + |v|^(2/e) = 1`` seen from the centre.

    ``phi`` (in [0, pi/2]) is the direction of the point in the *scaled* plane ``(a u, b v)``. Unlike
    the angle of the explicit form, whose box corners sit within ~1e-15 of pi/2 for small exponents,
    a direction resolves every part of the outline in float64. Logs keep large powers finite.
    """
    p = 2.0 / exponent
    cos, sin = np.cos(phi), np.sin(phi)
    cos = np.where(phi >= np.pi / 2, 0.0, cos)  # exactly on the axis at the quadrant's end
    with np.errstate(divide="ignore"):
        log_radius = -np.logaddexp(p * (np.log(cos) - np.log(a)), p * (np.log(sin) - np.log(b))) / p
    radius = np.exp(log_radius)
    return np.stack([cos * radius / a, sin * radius / b], axis=-1)


def _arc_length_split(a, b, exponent, start, stop, count, table=1024):
    """``count + 1`` points from direction ``start`` to ``stop`` spread along the outline ``(a u, b v)``.

    Points are even in a mix of arc length and turning angle: arc length alone leaves the rounded
    corners of box-like shapes (where all the turning happens) with no vertex. Returns the points
    and the outline's length.
    """
    phi = np.linspace(start, stop, table)
    scaled = _superellipse_points(phi, a, b, exponent) * (a, b)
    steps = np.diff(scaled, axis=0)
    length = np.linalg.norm(steps, axis=-1)
    turning = np.abs(np.diff(np.unwrap(np.arctan2(steps[:, 1], steps[:, 0]))))
    measure = length / max(length.sum(), 1e-300)
    if turning.sum() > 1e-9:
        measure = measure + np.concatenate([[0.0], turning]) / turning.sum()
    cumulative = np.concatenate([[0.0], np.cumsum(measure)])
    if cumulative[-1] > 0:
        phi = np.interp(np.linspace(0.0, cumulative[-1], count + 1), cumulative, phi)
    else:
        phi = np.linspace(start, stop, count + 1)
    return _superellipse_points(phi, a, b, exponent), length.sum()


def _superellipse_quadrant(a, b, exponent, count):
    """``count + 1`` unit-curve points from (1, 0) to (0, 1), even in arc length of ``(a u, b v)``.

    The corner (the diagonal point, where box-like outlines turn) is always a vertex, so the flat
    sides of boxes are meshed exactly however few vertices there are.
    """
    corner = np.arctan2(b, a)
    _, first = _arc_length_split(a, b, exponent, 0.0, corner, 1)
    _, second = _arc_length_split(a, b, exponent, corner, np.pi / 2, 1)
    n_first = int(np.clip(round(count * first / max(first + second, 1e-300)), 1, count - 1))
    low, _ = _arc_length_split(a, b, exponent, 0.0, corner, n_first)
    high, _ = _arc_length_split(a, b, exponent, corner, np.pi / 2, count - n_first)
    return np.concatenate([low, high[1:]])


def _profile_grid(scale, exponents, resolution):
    """Unit latitude profile ``(m1, m2)`` (interior rings, south to north) and longitude loop ``(h1, h2)``.

    A superquadric is the spherical product ``(a1 m1 h1, a2 m1 h2, a3 m2)`` of these two unit
    superellipses (exponents e1 and e2), so any parametrisation of the curves gives surface points.
    """
    a1, a2, a3 = (float(v) for v in np.asarray(scale))
    e1, e2 = (float(v) for v in exponents)
    quarter = resolution // 4
    around = _superellipse_quadrant(a1, a2, e2, quarter)
    loop = np.concatenate(
        [around[:-1], (around[::-1] * (-1, 1))[:-1], (around * (-1, -1))[:-1], (around[::-1] * (1, -1))[:-1]]
    )
    north = _superellipse_quadrant(max(a1, a2), a3, e1, quarter)  # equator (1, 0) to pole (0, 1)
    rings = np.concatenate([(north[::-1] * (1, -1))[1:], north[1:-1]])
    return rings, loop


def mesh(
    scale: ArrayLike,
    exponents: ArrayLike,
    rotation: ArrayLike | None = None,
    translation: ArrayLike | None = None,
    resolution: int = 32,
) -> "trimesh.Trimesh":
    """Watertight triangle mesh of one superquadric.

    Vertices lie exactly on the surface, spaced evenly in arc length along the latitude and
    longitude outlines with their corners always included, and single vertices at the poles: no
    seam, no duplicate vertex and no zero-area triangle, and flat box faces stay flat.

    Parameters
    ----------
    scale : (3,) array_like
    exponents : (2,) array_like
    rotation : (3, 3) array_like, optional
        Local-to-world rotation; identity by default.
    translation : (3,) array_like, optional
        Centre in the world; origin by default.
    resolution : int
        Vertices around the equator (rounded down to a multiple of 4, at least 8); there are
        ``resolution // 2 - 1`` latitude rings.

    Returns
    -------
    trimesh.Trimesh
        Mesh with outward-facing triangles.
    """
    import trimesh

    resolution = max(8, int(resolution) // 4 * 4)
    vertices = surface_grid(scale, exponents, resolution)
    faces = _grid_faces(resolution // 2 - 1, resolution)
    if rotation is not None:
        vertices = vertices @ np.asarray(rotation, dtype=np.float64).T
    if translation is not None:
        vertices = vertices + np.asarray(translation, dtype=np.float64)
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)


def surface_grid(scale: ArrayLike, exponents: ArrayLike, resolution: int = 32) -> np.ndarray:
    """The vertices of :func:`mesh` in the local frame: exact surface points, corners included.

    Parameters
    ----------
    scale : (3,) array_like
    exponents : (2,) array_like
    resolution : int
        Points around the equator (rounded down to a multiple of 4, at least 8).

    Returns
    -------
    (resolution * (resolution // 2 - 1) + 2, 3) ndarray
        The south pole, the latitude rings (south to north, each ``resolution`` points around),
        the north pole.
    """
    resolution = max(8, int(resolution) // 4 * 4)
    rings, loop = _profile_grid(scale, exponents, resolution)
    a1, a2, a3 = (float(v) for v in np.asarray(scale))
    grid = np.stack(
        [
            a1 * rings[:, None, 0] * loop[None, :, 0],
            a2 * rings[:, None, 0] * loop[None, :, 1],
            a3 * np.broadcast_to(rings[:, None, 1], (len(rings), len(loop))),
        ],
        axis=-1,
    ).reshape(-1, 3)
    return np.concatenate([[[0.0, 0.0, -a3]], grid, [[0.0, 0.0, a3]]])


def _grid_faces(n_rings, n_around):
    """Faces of a latitude/longitude grid with pole vertices 0 and last; counter-clockwise outward."""
    ring = lambda i: 1 + i * n_around  # noqa: E731 - index of ring i's first vertex
    j = np.arange(n_around)
    k = (j + 1) % n_around
    north = 1 + n_rings * n_around
    faces = [np.stack([np.zeros_like(j), ring(0) + k, ring(0) + j], -1)]
    for i in range(n_rings - 1):
        lo, hi = ring(i), ring(i + 1)
        faces.append(np.stack([lo + j, lo + k, hi + k], -1))
        faces.append(np.stack([lo + j, hi + k, hi + j], -1))
    top = ring(n_rings - 1)
    faces.append(np.stack([top + j, top + k, np.full_like(j, north)], -1))
    return np.concatenate(faces)


def sample_surface(
    scale: ArrayLike,
    exponents: ArrayLike,
    count: int,
    seed: int | np.random.Generator | None = None,
    resolution: int = 96,
    surface: "trimesh.Trimesh | None" = None,
) -> np.ndarray:
    """Near-uniform random points on the surface of one superquadric (local frame).

    Points are drawn area-uniformly on a fine mesh and pushed radially onto the exact surface,
    which approximates equal-distance sampling (Pilu & Fisher 1995) for every exponent.

    Parameters
    ----------
    scale : (3,) array_like
    exponents : (2,) array_like
    count : int
        Number of points.
    seed : int or numpy.random.Generator, optional
        Makes the sample repeatable.
    resolution : int
        Resolution of the intermediate mesh.
    surface : trimesh.Trimesh, optional
        That mesh (local frame, :func:`mesh` at ``resolution``) when the caller has built it.

    Returns
    -------
    (count, 3) ndarray
        Points with ``F = 1`` up to rounding.
    """
    surface = mesh(scale, exponents, resolution=resolution) if surface is None else surface
    rng = np.random.default_rng(seed)
    triangles = surface.triangles
    area = surface.area_faces
    face = rng.choice(len(area), size=int(count), p=area / area.sum())
    u, v = rng.random((2, int(count)))
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    tri = triangles[face]
    points = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    return project_to_surface(points, scale, exponents)


def project_to_surface(points: ArrayLike, scale: ArrayLike, exponents: ArrayLike) -> np.ndarray:
    """Move local points along the ray from the centre onto the surface (centre stays put)."""
    points = np.asarray(points, dtype=np.float64)
    e1 = np.asarray(exponents, dtype=np.float64)[..., 0]
    log_f = _log_inside_outside(points, scale, exponents)
    factor = np.exp(np.where(np.isfinite(log_f), -0.5 * e1 * log_f, 0.0))
    return points * factor[..., None]


def volume(scale: ArrayLike, exponents: ArrayLike) -> np.ndarray:
    """Closed-form volume ``2 a1 a2 a3 e1 e2 B(e1/2 + 1, e1) B(e2/2, e2/2)`` (Jaklič et al. 2000).

    Parameters
    ----------
    scale : (..., 3) array_like
    exponents : (..., 2) array_like

    Returns
    -------
    (...) ndarray
        Volume in cubed units of ``scale``.
    """
    from scipy.special import betaln  # imported here: scipy.special costs 0.2 s of every CLI start

    scale = np.asarray(scale, dtype=np.float64)
    exponents = np.asarray(exponents, dtype=np.float64)
    e1, e2 = exponents[..., 0], exponents[..., 1]
    log_beta = betaln(e1 / 2 + 1, e1) + betaln(e2 / 2, e2 / 2)
    return 2 * np.prod(scale, axis=-1) * e1 * e2 * np.exp(log_beta)


def _dual_norm(values, exponent):
    """Norm dual to the ``2/exponent`` norm over the last axis (the max norm once the shape is non-convex).

    ``exponent`` broadcasts against ``values[..., 0]``. Scaled by the largest entry so that very large
    dual exponents neither overflow nor underflow.
    """
    values = np.abs(values)
    largest = values.max(axis=-1)
    exponent = np.broadcast_to(np.asarray(exponent, dtype=np.float64), largest.shape)
    convex = exponent < 2  # 2/e <= 1: the convex hull is a cross-polytope, whose dual is the max norm
    dual = 2.0 / (2.0 - np.where(convex, exponent, 1.0))
    safe = np.where(largest > 0, largest, 1.0)
    norm = largest * np.sum((values / safe[..., None]) ** dual[..., None], axis=-1) ** (1.0 / dual)
    return np.where(convex, norm, largest)


def support(directions: ArrayLike, scale: ArrayLike, exponents: ArrayLike) -> np.ndarray:
    """Support function ``max over the surface of <d, x>`` of superquadrics (local frame).

    The superquadric is the unit ball of the nested norm ``|| (||(x/a1, y/a2)||_(2/e2), z/a3) ||_(2/e1)``,
    so its support function is the nested dual norm of ``(a1 d1, a2 d2, a3 d3)``: exact, closed form.

    Parameters
    ----------
    directions : (..., 3) array_like
    scale : (..., 3) array_like
        Broadcasts against ``directions``.
    exponents : (..., 2) array_like
        Broadcasts against ``directions[..., :2]``.

    Returns
    -------
    (...) ndarray
    """
    scaled = np.asarray(directions, dtype=np.float64) * np.asarray(scale, dtype=np.float64)
    exponents = np.asarray(exponents, dtype=np.float64)
    ring = _dual_norm(scaled[..., :2], exponents[..., 1])
    return _dual_norm(np.stack([ring, scaled[..., 2]], axis=-1), exponents[..., 0])


def bounds(
    scale: ArrayLike, exponents: ArrayLike, rotation: ArrayLike | None = None, translation: ArrayLike | None = None
) -> np.ndarray:
    """Exact axis-aligned bounds of placed superquadrics, shape (..., 2, 3) (min row, max row).

    The half-extent along world axis k is the support function in the direction ``R^T e_k``.

    Parameters
    ----------
    scale : (..., 3) array_like
    exponents : (..., 2) array_like
    rotation : (..., 3, 3) array_like, optional
        Local-to-world rotations; identity by default.
    translation : (..., 3) array_like, optional
        Centres; the origin by default.
    """
    scale = np.asarray(scale, dtype=np.float64)
    exponents = np.asarray(exponents, dtype=np.float64)
    rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    centre = np.zeros(3) if translation is None else np.asarray(translation, dtype=np.float64)
    half = support(rotation, scale[..., None, :], exponents[..., None, :])  # row k of R is R^T e_k
    return np.stack([centre - half, centre + half], axis=-2)


def gauge_gradient(points: ArrayLike, scale: ArrayLike, exponents: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The gauge ``G = F^(e1/2)`` of local points and its gradient.

    G is the nested norm whose unit ball is the superquadric: 1 on the surface, homogeneous of
    degree 1 (``G(s x) = s G(x)``), convex for exponents up to 2. Unlike F it stays near the
    distance scale of the primitive for every exponent, which keeps Newton steps on it well
    conditioned; its gradient is normal to the surface.

    Parameters
    ----------
    points, scale, exponents : see :func:`inside_outside`.

    Returns
    -------
    gauge : (...) ndarray
    gradient : (..., 3) ndarray
        0 at the centre.
    """
    points = np.asarray(points, dtype=np.float64)
    scale = np.asarray(scale, dtype=np.float64)
    exponents = np.asarray(exponents, dtype=np.float64)
    e1, e2 = exponents[..., 0], exponents[..., 1]
    # log(0) as log(1e-300): exp of the shares below underflows to exactly 0, without warnings
    log_ratio = np.log(np.maximum(np.abs(points), 1e-300)) - np.log(scale)
    u, v = log_ratio[..., 0] * (2 / e2), log_ratio[..., 1] * (2 / e2)
    ring = np.logaddexp(u, v)
    xy, z = ring * (e2 / e1), log_ratio[..., 2] * (2 / e1)
    log_f = np.minimum(np.logaddexp(xy, z), _LOG_MAX)
    share_xy = np.exp(xy - log_f)
    # d log G / d x_i = k_i / x_i, with the shares k summing to 1 (Euler: G is of degree 1)
    shares = np.empty(points.shape)
    shares[..., 0] = share_xy * np.exp(u - ring)
    shares[..., 1] = share_xy * np.exp(v - ring)
    shares[..., 2] = np.exp(z - log_f)
    gauge = np.exp(0.5 * e1 * log_f)
    gradient = np.divide(shares, points, out=np.zeros(points.shape), where=points != 0)
    return gauge, gradient * gauge[..., None]
