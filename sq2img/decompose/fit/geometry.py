"""Differentiable superquadric geometry in PyTorch (the twin of :mod:`sq2img.superquadric`).

Conventions match the numpy module: exponents ``(e1, e2)`` with ``e1`` shaping latitude (z) and
``e2`` longitude (the xy cross-section); a primitive maps local to world coordinates by
``world = R @ local + t``; quaternions are ``w, x, y, z``. Every function broadcasts over leading
dimensions and keeps the caller's device and dtype.

The inside-outside function is evaluated in log space: with exponents down to 0.1 the powers reach
``2 / 0.1 = 20``, which overflows float32 for points a few scales away from the primitive.
"""

import itertools
import math

import torch

_TINY = 1e-12


def signed_power(x: torch.Tensor, p: torch.Tensor | float) -> torch.Tensor:
    """``sign(x) * |x| ** p``, with a finite gradient at 0.

    Parameters
    ----------
    x, p : torch.Tensor
        Broadcastable tensors; ``p > 0``.

    Returns
    -------
    torch.Tensor
        Same broadcast shape as ``x`` and ``p``.
    """
    return torch.sign(x) * torch.exp(p * torch.log(torch.abs(x).clamp_min(_TINY)))


def log_inside_outside(points: torch.Tensor, scale: torch.Tensor, exponents: torch.Tensor) -> torch.Tensor:
    """Natural log of the inside-outside function F of Eq. 1 (F < 1 inside, 1 on the surface).

    Parameters
    ----------
    points : (..., 3) torch.Tensor
        Points in the primitive's local frame (same units as ``scale``).
    scale : (..., 3) torch.Tensor
        Semi-axes ``a1, a2, a3`` (> 0).
    exponents : (..., 2) torch.Tensor
        Shape exponents ``e1, e2`` (> 0).

    Returns
    -------
    (...) torch.Tensor
        ``log F(points)``; finite for every finite input, including the origin.
    """
    e1 = exponents[..., 0]
    e2 = exponents[..., 1]
    logs = torch.log((torch.abs(points) / scale).clamp_min(_TINY))
    xy = torch.logsumexp(torch.stack([logs[..., 0], logs[..., 1]], -1) * (2.0 / e2)[..., None], -1)
    return torch.logaddexp(xy * (e2 / e1), logs[..., 2] * (2.0 / e1))


def inside_outside(points: torch.Tensor, scale: torch.Tensor, exponents: torch.Tensor) -> torch.Tensor:
    """Inside-outside function F of Eq. 1, shapes as in :func:`log_inside_outside`.

    Returns
    -------
    (...) torch.Tensor
        ``F(points)`` (may be ``inf`` far away; use :func:`log_inside_outside` for stability).
    """
    return torch.exp(log_inside_outside(points, scale, exponents))


def radial_distance(points: torch.Tensor, scale: torch.Tensor, exponents: torch.Tensor) -> torch.Tensor:
    """Radial distance of Eq. 2, ``|x| * |1 - F(x) ** (-e1 / 2)|``, in local coordinates.

    Parameters
    ----------
    points : (..., 3) torch.Tensor
        Local-frame points.
    scale : (..., 3) torch.Tensor
        Semi-axes.
    exponents : (..., 2) torch.Tensor
        Exponents ``e1, e2``.

    Returns
    -------
    (...) torch.Tensor
        Distance along the ray from the centre to the surface, in the units of ``points``.
    """
    log_f = log_inside_outside(points, scale, exponents)
    norm = torch.sqrt((points * points).sum(-1) + _TINY)
    return norm * torch.abs(1.0 - torch.exp(-0.5 * exponents[..., 0] * log_f))


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices of quaternions ``w, x, y, z`` (normalised here): (..., 4) -> (..., 3, 3)."""
    q = q / torch.sqrt((q * q).sum(-1, keepdim=True) + _TINY)
    w, x, y, z = q.unbind(-1)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return torch.stack([torch.stack(r, -1) for r in rows], -2)


def matrix_to_quaternion(matrix: torch.Tensor) -> torch.Tensor:
    """Quaternions (w >= 0) of rotation matrices, (..., 3, 3) -> (..., 4), Shepperd's method."""
    m = matrix
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    candidates = torch.stack(
        [
            torch.stack(
                [
                    1 + trace,
                    m[..., 2, 1] - m[..., 1, 2],
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 2, 1] - m[..., 1, 2],
                    1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 0, 1] + m[..., 1, 0],
                    1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
                    m[..., 1, 2] + m[..., 2, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 1, 0] - m[..., 0, 1],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
                ],
                -1,
            ),
        ],
        -2,
    )
    pivots = torch.stack([trace, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    choice = pivots.argmax(-1)
    q = torch.gather(candidates, -2, choice[..., None, None].expand(*choice.shape, 1, 4))[..., 0, :]
    q = q / torch.sqrt((q * q).sum(-1, keepdim=True) + _TINY)
    return torch.where(q[..., :1] < 0, -q, q)


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from the continuous 6D representation (Zhou et al. 2019).

    Parameters
    ----------
    d6 : (..., 6) torch.Tensor
        Two 3-vectors; Gram-Schmidt makes them the first two columns of the matrix.

    Returns
    -------
    (..., 3, 3) torch.Tensor
    """
    a, b = d6[..., :3], d6[..., 3:]
    c1 = a / torch.sqrt((a * a).sum(-1, keepdim=True) + 1e-8)
    b = b - (c1 * b).sum(-1, keepdim=True) * c1
    c2 = b / torch.sqrt((b * b).sum(-1, keepdim=True) + 1e-8)
    c3 = torch.cross(c1, c2, dim=-1)
    return torch.stack([c1, c2, c3], -1)


def to_local(points: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """World points into every primitive's frame: ``local = R^T (x - t)``.

    Parameters
    ----------
    points : (..., N, 3) torch.Tensor
        World points.
    rotation : (..., P, 3, 3) torch.Tensor
        Local-to-world rotations.
    translation : (..., P, 3) torch.Tensor
        Primitive centres.

    Returns
    -------
    (..., P, N, 3) torch.Tensor
    """
    diff = points[..., None, :, :] - translation[..., :, None, :]
    return torch.einsum("...pnk,...pkj->...pnj", diff, rotation)


def to_world(local: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Local points of each primitive to world: (..., P, S, 3) -> (..., P, S, 3)."""
    return torch.einsum("...pij,...psj->...psi", rotation, local) + translation[..., :, None, :]


def surface_points(
    eta: torch.Tensor, omega: torch.Tensor, scale: torch.Tensor, exponents: torch.Tensor
) -> torch.Tensor:
    """Explicit surface ``s(eta, omega)`` of the supplementary, in local coordinates.

    Parameters
    ----------
    eta : (...) torch.Tensor
        Latitude in [-pi/2, pi/2] (radians).
    omega : (...) torch.Tensor
        Longitude in [-pi, pi] (radians).
    scale : (..., 3) torch.Tensor
        Semi-axes.
    exponents : (..., 2) torch.Tensor
        Exponents ``e1, e2``.

    Returns
    -------
    (..., 3) torch.Tensor
    """
    e1, e2 = exponents[..., 0], exponents[..., 1]
    ce = signed_power(torch.cos(eta), e1)
    return torch.stack(
        [
            scale[..., 0] * ce * signed_power(torch.cos(omega), e2),
            scale[..., 1] * ce * signed_power(torch.sin(omega), e2),
            scale[..., 2] * signed_power(torch.sin(eta), e1),
        ],
        -1,
    )


def axis_aligned_rotations(count: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Rotations that turn an object into axis-aligned orientations, the identity first.

    Parameters
    ----------
    count : {1, 6, 24}
        1: the identity; 6: one rotation per axis turned up (each of +-x, +-y, +-z onto +z);
        24: all rotations of the cube.

    Returns
    -------
    (count, 3, 3) torch.Tensor
    """
    cube = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            turn = torch.zeros(3, 3, dtype=torch.float64)
            turn[range(3), perm] = torch.tensor(signs, dtype=torch.float64)
            if torch.linalg.det(turn) > 0:
                cube.append(turn)
    if count == 6:  # the first of the cube's rotations that takes each axis onto +z (row 2)
        ups: dict[tuple[float, ...], torch.Tensor] = {}
        for turn in cube:
            ups.setdefault(tuple(turn[2].tolist()), turn)
        cube = list(ups.values())
    elif count not in (1, 24):
        raise ValueError(f"axis_aligned_rotations: count={count!r}: use 1, 6 or 24")
    return torch.stack(cube[:count]).to(dtype)


def fibonacci_directions(
    count: int, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """``count`` near-uniform unit vectors on the sphere (Fibonacci lattice), shape (count, 3)."""
    i = torch.arange(count, device=device, dtype=torch.float64) + 0.5
    z = 1.0 - 2.0 * i / count
    r = torch.sqrt((1.0 - z * z).clamp_min(0.0))
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], -1).to(dtype)


def project_directions(directions: torch.Tensor, scale: torch.Tensor, exponents: torch.Tensor) -> torch.Tensor:
    """Points on the surface along ``scale * direction``, differentiable in shape parameters.

    A direction ``u`` is stretched to ``v = scale * u`` and moved radially onto the surface,
    ``v * F(v) ** (-e1 / 2)``. Stretching first spreads samples along elongated primitives, which
    plain central projection would leave bare at their ends.

    Parameters
    ----------
    directions : (S, 3) or (..., S, 3) torch.Tensor
        Unit vectors (e.g. :func:`fibonacci_directions`).
    scale : (..., 3) torch.Tensor
        Semi-axes.
    exponents : (..., 2) torch.Tensor
        Exponents.

    Returns
    -------
    (..., S, 3) torch.Tensor
        Local-frame surface points.
    """
    v = directions * scale[..., None, :]
    log_f = log_inside_outside(v, scale[..., None, :], exponents[..., None, :])
    return v * torch.exp(-0.5 * exponents[..., None, 0:1] * log_f[..., None])


def sample_surface(
    scale: torch.Tensor,
    exponents: torch.Tensor,
    rotation: torch.Tensor,
    translation: torch.Tensor,
    directions: torch.Tensor,
) -> torch.Tensor:
    """World-frame surface samples of every primitive.

    Parameters
    ----------
    scale : (..., P, 3) torch.Tensor
    exponents : (..., P, 2) torch.Tensor
    rotation : (..., P, 3, 3) torch.Tensor
    translation : (..., P, 3) torch.Tensor
    directions : (S, 3) torch.Tensor
        Sampling directions shared by all primitives.

    Returns
    -------
    (..., P, S, 3) torch.Tensor
    """
    return to_world(project_directions(directions, scale, exponents), rotation, translation)


def surface_normals(local: torch.Tensor, scale: torch.Tensor, exponents: torch.Tensor) -> torch.Tensor:
    """Outward unit normals (local frame) at local points, from the gradient of log F.

    Parameters
    ----------
    local : (..., 3) torch.Tensor
        Points on or near the surface.
    scale, exponents : (..., 3), (..., 2) torch.Tensor

    Returns
    -------
    (..., 3) torch.Tensor
    """
    e1, e2 = exponents[..., 0:1], exponents[..., 1:2]
    q = (torch.abs(local) / scale).clamp_min(1e-6)
    sign = torch.where(local < 0, -1.0, 1.0).to(local.dtype)
    xy = q[..., 0:1] ** (2 / e2) + q[..., 1:2] ** (2 / e2)
    gxy = xy ** (e2 / e1 - 1) * (2 / e1) * q[..., :2] ** (2 / e2 - 1) / scale[..., :2]
    gz = (2 / e1) * q[..., 2:3] ** (2 / e1 - 1) / scale[..., 2:3]
    g = torch.cat([gxy, gz], -1) * sign
    g = torch.nan_to_num(g, nan=0.0, posinf=1e6, neginf=-1e6)
    return g / torch.sqrt((g * g).sum(-1, keepdim=True) + _TINY)


def surface_area(scale: torch.Tensor, exponents: torch.Tensor, resolution: int = 16) -> torch.Tensor:
    """Approximate surface area of each primitive from a triangulated explicit-form grid.

    Parameters
    ----------
    scale : (..., 3) torch.Tensor
    exponents : (..., 2) torch.Tensor
    resolution : int
        Latitude steps (twice as many longitude steps).

    Returns
    -------
    (...) torch.Tensor
        Area in squared units of ``scale``.
    """
    eta = torch.linspace(-math.pi / 2, math.pi / 2, resolution, dtype=scale.dtype, device=scale.device)
    omega = torch.linspace(-math.pi, math.pi, 2 * resolution, dtype=scale.dtype, device=scale.device)
    ee, oo = torch.meshgrid(eta, omega, indexing="ij")
    grid = surface_points(ee, oo, scale[..., None, None, :], exponents[..., None, None, :])  # (..., R, 2R, 3)
    a, b = grid[..., :-1, :-1, :], grid[..., :-1, 1:, :]
    c, d = grid[..., 1:, 1:, :], grid[..., 1:, :-1, :]
    first = torch.linalg.norm(torch.cross(b - a, c - a, dim=-1), dim=-1)
    second = torch.linalg.norm(torch.cross(c - a, d - a, dim=-1), dim=-1)
    return 0.5 * (first + second).sum((-1, -2))
