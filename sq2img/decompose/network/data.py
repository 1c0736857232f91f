"""Procedural training objects: furniture-like assemblies of superquadrics, sampled as point clouds.

No labelled or pretrained data can be downloaded here, so the self-supervised network is trained
on synthetic objects. :func:`random_parts` builds the primitives of one object (tables, chairs,
sofas, shelves, lamps, plants, beds, cabinets, animals, vessels and random compositions) with z up and sizes in
metres; :func:`sample_object` turns them into an area-uniform cloud of the *outer* surface (points
buried inside another part are dropped) with normals. :func:`augment` applies the training-time
perturbations: rotation about up, small tilts, noise, uneven density and partial views.
"""

import math
from collections.abc import Mapping, Sequence
from typing import TypeVar

import numpy as np
import torch

from sq2img.decompose.fit import geometry

# normalise keeps the caller's array type.
ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)

FURNITURE = ("table", "chair", "sofa", "shelf", "lamp", "plant", "bed", "cabinet")
# Rounded, organic objects (issue 13: the network under-segmented animals and vessels it never saw).
ORGANIC = ("animal", "vessel")
CATEGORIES = (*FURNITURE, *ORGANIC, "random")

_Z_TO_X = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
_Z_TO_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _part(scale, exponents, translation, rotation=None):
    """One primitive as a dict of float64 arrays (scale (3,), exponents (2,), R (3,3), t (3,))."""
    return {
        "scale": np.asarray(scale, dtype=np.float64),
        "exponents": np.asarray(exponents, dtype=np.float64),
        "rotation": np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64),
        "translation": np.asarray(translation, dtype=np.float64),
    }


def _box(rng, centre, half, rotation=None):
    e = rng.uniform(0.1, 0.35, size=2)
    return _part(half, e, centre, rotation)


def _cylinder(rng, centre, radius, half_height, axis="z"):
    rotation = {"z": None, "x": _Z_TO_X, "y": _Z_TO_Y}[axis]
    e = (rng.uniform(0.1, 0.3), rng.uniform(0.9, 1.1))
    return _part((radius, radius, half_height), e, centre, rotation)


def _blob(rng, centre, half):
    return _part(half, rng.uniform(0.6, 1.3, size=2), centre)


def _rotation_z(degrees):
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rotation_x(degrees):
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _legs(rng, half_x, half_y, height, round_legs):
    """Four legs under a top of half extents (half_x, half_y), standing on z = 0."""
    r = rng.uniform(0.015, 0.04)
    inset = rng.uniform(0.0, 0.06)
    parts = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            c = (sx * (half_x - r - inset), sy * (half_y - r - inset), height / 2)
            if round_legs:
                parts.append(_cylinder(rng, c, r, height / 2))
            else:
                parts.append(_box(rng, c, (r, r, height / 2)))
    return parts


def _table(rng):
    hx, hy = rng.uniform(0.3, 0.9), rng.uniform(0.3, 0.6)
    h = rng.uniform(0.4, 0.8)
    t = rng.uniform(0.015, 0.04)
    if rng.random() < 0.3:
        r = min(hx, hy)
        top = _part((r, r, t), (rng.uniform(0.1, 0.3), 1.0), (0, 0, h + t))
        stem = _cylinder(rng, (0, 0, h / 2), rng.uniform(0.03, 0.07), h / 2)
        foot = _part((r * 0.5, r * 0.5, 0.02), (0.2, 1.0), (0, 0, 0.02))
        return [top, stem, foot]
    top = _box(rng, (0, 0, h + t), (hx, hy, t))
    return [top] + _legs(rng, hx, hy, h, rng.random() < 0.5)


def _chair(rng):
    hx, hy = rng.uniform(0.2, 0.3), rng.uniform(0.2, 0.3)
    h = rng.uniform(0.38, 0.5)
    t = rng.uniform(0.02, 0.05)
    parts = [_box(rng, (0, 0, h + t), (hx, hy, t))]
    parts += _legs(rng, hx, hy, h, rng.random() < 0.5)
    bh = rng.uniform(0.2, 0.4)
    tilt = rng.uniform(-12, 0)
    back = _box(rng, (0, -hy + 0.02, h + 2 * t + bh), (hx, 0.02, bh), _rotation_x(tilt))
    parts.append(back)
    if rng.random() < 0.3:
        for sx in (-1, 1):
            parts.append(_box(rng, (sx * hx, 0, h + 2 * t + 0.1), (0.02, hy, 0.02)))
    return parts


def _sofa(rng):
    hx, hy = rng.uniform(0.6, 1.1), rng.uniform(0.35, 0.5)
    hb = rng.uniform(0.12, 0.22)
    parts = [_box(rng, (0, 0, hb), (hx, hy, hb))]
    back_h = rng.uniform(0.2, 0.35)
    parts.append(_box(rng, (0, -hy + 0.08, 2 * hb + back_h), (hx, 0.08, back_h)))
    arm_h = rng.uniform(0.08, 0.2)
    for sx in (-1, 1):
        parts.append(_box(rng, (sx * (hx - 0.07), 0, 2 * hb + arm_h), (0.07, hy, arm_h)))
    cushions = int(rng.integers(0, 4))
    for k in range(cushions):
        w = (hx - 0.14) / max(cushions, 1)
        cx = -hx + 0.14 + w * (2 * k + 1) - 0.0
        parts.append(_blob(rng, (cx - 0.07, 0.05, 2 * hb + 0.05), (w * 0.95, hy * 0.7, 0.06)))
    return parts


def _shelf(rng):
    hx, hy, hz = rng.uniform(0.3, 0.6), rng.uniform(0.15, 0.25), rng.uniform(0.4, 1.0)
    t = rng.uniform(0.01, 0.025)
    parts = [_box(rng, (sx * (hx - t), 0, hz), (t, hy, hz)) for sx in (-1, 1)]
    boards = int(rng.integers(2, 6))
    for k in range(boards):
        z = t + (2 * hz - 2 * t) * k / (boards - 1)
        parts.append(_box(rng, (0, 0, z), (hx - 2 * t, hy, t)))
    if rng.random() < 0.5:
        parts.append(_box(rng, (0, -hy + t, hz), (hx, t, hz)))
    return parts


def _lamp(rng):
    h = rng.uniform(0.3, 1.6)
    base_r = rng.uniform(0.08, 0.2)
    parts = [_part((base_r, base_r, 0.02), (rng.uniform(0.1, 0.4), 1.0), (0, 0, 0.02))]
    parts.append(_cylinder(rng, (0, 0, h / 2), rng.uniform(0.01, 0.025), h / 2))
    shade_r = rng.uniform(0.1, 0.25)
    parts.append(_part((shade_r, shade_r, shade_r * rng.uniform(0.5, 1.0)), (rng.uniform(0.2, 1.0), 1.0), (0, 0, h)))
    return parts


def _plant(rng):
    pr = rng.uniform(0.08, 0.2)
    ph = rng.uniform(0.08, 0.2)
    parts = [_cylinder(rng, (0, 0, ph), pr, ph)]
    for _ in range(int(rng.integers(1, 5))):
        c = (rng.normal(0, pr * 0.6), rng.normal(0, pr * 0.6), 2 * ph + rng.uniform(0.1, 0.5))
        parts.append(_blob(rng, c, rng.uniform(0.08, 0.25, size=3)))
    return parts


def _bed(rng):
    hx, hy = rng.uniform(0.45, 0.9), rng.uniform(0.9, 1.1)
    hf = rng.uniform(0.1, 0.2)
    parts = [_box(rng, (0, 0, hf), (hx, hy, hf))]
    hm = rng.uniform(0.06, 0.12)
    parts.append(_box(rng, (0, 0, 2 * hf + hm), (hx * 0.97, hy * 0.97, hm)))
    head_h = rng.uniform(0.25, 0.5)
    parts.append(_box(rng, (0, -hy - 0.03, head_h), (hx, 0.03, head_h)))
    for k in range(int(rng.integers(0, 3))):
        cx = 0.0 if k == 0 and rng.random() < 0.5 else rng.uniform(-hx / 2, hx / 2)
        parts.append(_blob(rng, (cx, -hy + 0.25, 2 * hf + 2 * hm + 0.05), (0.3, 0.15, 0.06)))
    return parts


def _cabinet(rng):
    hx, hy, hz = rng.uniform(0.2, 0.6), rng.uniform(0.2, 0.35), rng.uniform(0.3, 1.0)
    lift = rng.uniform(0.0, 0.12)
    parts = [_box(rng, (0, 0, lift + hz), (hx, hy, hz))]
    if lift > 0.04:
        parts += _legs(rng, hx, hy, lift, rng.random() < 0.5)
    if rng.random() < 0.5:
        parts.append(_box(rng, (0, 0, 2 * (lift + hz) + 0.015), (hx * 1.05, hy * 1.05, 0.015)))
    return parts


def _round(rng, low=0.5, high=1.2):
    """Exponents of a rounded part (ellipsoid-like, from squarish to slightly pinched)."""
    return rng.uniform(low, high, size=2)


def _animal(rng):
    """A four-legged animal: body, head (on a neck or not), legs, tail and ears, all rounded."""
    bl, bw, bh = rng.uniform(0.15, 0.55), rng.uniform(0.06, 0.22), rng.uniform(0.06, 0.2)
    leg = rng.uniform(0.03, 0.3)  # half length of a leg
    z = 2 * leg + 0.6 * bh
    parts = [_part((bl, bw, bh), _round(rng), (0, 0, z))]
    radius = rng.uniform(0.2, 0.45) * min(bw, bh)
    for sx in (-1, 1):
        for sy in (-1, 1):
            splay = _rotation_x(sy * rng.uniform(-10, 10))
            centre = (sx * bl * rng.uniform(0.5, 0.8), sy * bw * rng.uniform(0.3, 0.7), leg + 0.15 * bh)
            parts.append(_part((radius, radius, leg + 0.2 * bh), _round(rng, 0.6, 1.1), centre, splay))
    head = rng.uniform(0.5, 1.1) * max(bw, bh) * rng.uniform(0.8, 1.25, size=3)
    lift = rng.uniform(0.0, 0.25)
    centre = np.array([bl * rng.uniform(0.8, 1.1) + 0.5 * head[0], 0.0, z + 0.5 * bh + lift])
    parts.append(_part(head, _round(rng), centre))
    if lift > 0.08:  # a neck from the body's front to the head, tilted forward
        neck = (0.4 * head[1], 0.4 * head[1], 0.5 * (lift + bh))
        tilt = _rotation_z(90) @ _rotation_x(rng.uniform(15, 40)) @ _rotation_z(-90)
        parts.append(_part(neck, _round(rng), (bl * 0.85, 0, z + 0.5 * (bh + lift)), tilt))
    if rng.random() < 0.8:
        tail = rng.uniform(0.05, 0.3)
        tilt = _rotation_z(90) @ _rotation_x(-rng.uniform(20, 80)) @ _rotation_z(-90)
        base = (-bl - 0.4 * tail, 0, z + 0.4 * bh)
        parts.append(_part((0.35 * radius, 0.35 * radius, tail), _round(rng), base, tilt))
    for sy in (-1, 1)[: int(rng.integers(0, 3))]:
        ear = rng.uniform(0.02, 0.12)
        top = centre + (0.0, sy * 0.5 * head[1], head[2] + 0.7 * ear)
        parts.append(_part((0.3 * ear, 0.15 * ear, ear), _round(rng), top, _rotation_x(sy * rng.uniform(0, 25))))
    return parts


def _vessel(rng):
    """A bottle, vase, jug or pot: coaxial rounded sections, maybe a spout and a handle."""
    parts, z = [], 0.0
    radius = rng.uniform(0.05, 0.25)
    for _ in range(int(rng.integers(1, 4))):
        half = rng.uniform(0.03, 0.25)
        parts.append(
            _part((radius, radius * rng.uniform(0.9, 1.1), half), (rng.uniform(0.2, 1.2), 1.0), (0, 0, z + half))
        )
        z += 2 * half * rng.uniform(0.75, 1.0)
        radius *= rng.uniform(0.3, 1.2)
    widest = max(p["scale"][0] for p in parts)
    if rng.random() < 0.5:
        spout = rng.uniform(0.03, 0.12)
        tilt = _rotation_z(90) @ _rotation_x(-rng.uniform(30, 70)) @ _rotation_z(-90)
        parts.append(_part((0.2 * spout, 0.2 * spout, spout), _round(rng), (widest + 0.5 * spout, 0, 0.5 * z), tilt))
    if rng.random() < 0.5:
        grip = rng.uniform(0.2, 0.4) * z
        parts.append(_part((0.15 * grip, 0.08 * grip, grip), _round(rng), (-widest - 0.1 * grip, 0, 0.55 * z)))
    return parts


def _random(rng):
    count = int(rng.integers(1, 9))
    parts = []
    centre = np.zeros(3)
    for _ in range(count):
        half = rng.uniform(0.05, 0.4, size=3)
        e = rng.uniform(0.1, 1.9, size=2)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(0, math.pi)
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rot = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k
        parts.append(_part(half, e, centre.copy(), rot))
        # Parts touch or overlap their predecessor, like the pieces of a real object.
        step = rng.normal(size=3)
        centre = centre + step / np.linalg.norm(step) * rng.uniform(0.1, 0.4)
    return parts


_BUILDERS = {
    "table": _table,
    "chair": _chair,
    "sofa": _sofa,
    "shelf": _shelf,
    "lamp": _lamp,
    "plant": _plant,
    "bed": _bed,
    "cabinet": _cabinet,
    "animal": _animal,
    "vessel": _vessel,
    "random": _random,
}


def random_parts(rng: np.random.Generator, category: str | None = None) -> list[dict[str, np.ndarray]]:
    """The primitives of one procedural object.

    Parameters
    ----------
    rng : numpy.random.Generator
    category : str, optional
        One of :data:`CATEGORIES`; random when omitted (random compositions twice as often).

    Returns
    -------
    list of dict
        Each with ``scale`` (3,), ``exponents`` (2,), ``rotation`` (3, 3), ``translation`` (3,),
        metres, z up.
    """
    if category is None:
        category = _random_category(rng)
    return _BUILDERS[category](rng)


def _random_category(rng, mix=CATEGORIES):
    """A category of ``mix``, random compositions twice as often as each other one."""
    weights = np.array([2.0 if name == "random" else 1.0 for name in mix])
    return mix[int(rng.choice(len(mix), p=weights / weights.sum()))]


def _stack(parts):
    """Parts as float64 tensors: scale (P,3), exponents (P,2), rotation (P,3,3), translation (P,3)."""
    keys = ("scale", "exponents", "rotation", "translation")
    return [torch.as_tensor(np.stack([p[k] for p in parts])) for k in keys]


def _grid_mesh(scale, exponents, resolution):
    """Explicit-form grid surface of each primitive: vertices (P, V, 3) and faces (F, 3)."""
    eta = torch.linspace(-math.pi / 2, math.pi / 2, resolution, dtype=torch.float64)
    omega = torch.linspace(-math.pi, math.pi, 2 * resolution, dtype=torch.float64)
    ee, oo = torch.meshgrid(eta, omega, indexing="ij")
    verts = geometry.surface_points(ee.reshape(-1), oo.reshape(-1), scale[:, None], exponents[:, None])
    w = 2 * resolution
    i, j = torch.meshgrid(torch.arange(resolution - 1), torch.arange(w - 1), indexing="ij")
    a = (i * w + j).reshape(-1)
    faces = torch.cat([torch.stack([a, a + 1, a + w + 1], -1), torch.stack([a, a + w + 1, a + w], -1)])
    return verts, faces


def sample_object(
    parts: Sequence[Mapping[str, np.ndarray]], count: int, rng: np.random.Generator, oversample: float = 3.0
) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform samples of the outer surface of a union of primitives.

    Parameters
    ----------
    parts : list of dict
        As returned by :func:`random_parts`.
    count : int
        Number of points wanted.
    rng : numpy.random.Generator
    oversample : float
        Candidates drawn per kept point before buried points are removed.

    Returns
    -------
    points : (count, 3) float32 ndarray
        World coordinates (metres).
    normals : (count, 3) float32 ndarray
        Outward unit normals.
    """
    points, normals, _ = sample_labelled(parts, count, rng, oversample)
    return points, normals


def sample_labelled(
    parts: Sequence[Mapping[str, np.ndarray]], count: int, rng: np.random.Generator, oversample: float = 3.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`sample_object` that also says which part each point lies on.

    Returns
    -------
    points, normals : (count, 3) float32 ndarray
    part : (count,) int64 ndarray
        Index into ``parts`` of the primitive each point was sampled on.
    """
    scale, exponents, rotation, translation = _stack(parts)
    verts, faces = _grid_mesh(scale, exponents, 24)
    tri = verts[:, faces]  # (P, F, 3, 3)
    area = 0.5 * torch.linalg.norm(
        torch.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0], dim=-1), dim=-1
    )
    flat = area.reshape(-1).numpy()
    total = int(count * oversample)
    pick = rng.choice(flat.size, size=total, p=flat / flat.sum())
    prim = torch.as_tensor(pick // faces.shape[0])
    u, v = rng.random(total), rng.random(total)
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    t = tri.reshape(-1, 3, 3)[torch.as_tensor(pick)]
    local = (
        t[:, 0] + torch.as_tensor(u)[:, None] * (t[:, 1] - t[:, 0]) + torch.as_tensor(v)[:, None] * (t[:, 2] - t[:, 0])
    )
    normal_local = geometry.surface_normals(local, scale[prim], exponents[prim])
    world = torch.einsum("nij,nj->ni", rotation[prim], local) + translation[prim]
    normals = torch.einsum("nij,nj->ni", rotation[prim], normal_local)
    # Drop points buried inside another part: they are not visible on the real object.
    inside = geometry.log_inside_outside(
        geometry.to_local(world, rotation, translation), scale[:, None], exponents[:, None]
    )  # (P, M)
    own = torch.nn.functional.one_hot(prim, len(parts)).T.bool()
    buried = ((inside < math.log(0.98)) & ~own).any(0)
    keep = torch.nonzero(~buried)[:, 0].numpy()
    if keep.size == 0:
        keep = np.arange(total)
    idx = rng.choice(keep, size=count, replace=keep.size < count)
    return world[idx].numpy().astype(np.float32), normals[idx].numpy().astype(np.float32), prim[idx].numpy()


def normalise(points: ArrayT) -> tuple[ArrayT, ArrayT, ArrayT]:
    """Centre (bounding-box centre) and scale points into the sphere of radius 0.5.

    Parameters
    ----------
    points : (..., N, 3) torch.Tensor or ndarray

    Returns
    -------
    normalised : same type and shape as ``points``
    centre : (..., 3)
        Subtracted centre.
    factor : (...)
        Multiplier applied after centring (``1`` for degenerate clouds of one point).
    """
    if isinstance(points, torch.Tensor):
        centre = points.max(-2).values * 0.5 + points.min(-2).values * 0.5
        radius = torch.sqrt(((points - centre[..., None, :]) ** 2).sum(-1)).max(-1).values
        factor = 0.5 / torch.where(radius > 1e-9, radius, 0.5 * torch.ones_like(radius))
    else:
        centre = points.max(-2) * 0.5 + points.min(-2) * 0.5
        radius = np.sqrt(((points - centre[..., None, :]) ** 2).sum(-1)).max(-1)
        factor = 0.5 / np.where(radius > 1e-9, radius, 0.5 * np.ones_like(radius))
    return (points - centre[..., None, :]) * factor[..., None, None], centre, factor


def _random_rotation(rng, max_tilt_deg):
    tilt = _rotation_x(rng.uniform(-max_tilt_deg, max_tilt_deg))
    tilt = _rotation_z(rng.uniform(0, 360)) @ tilt
    return _rotation_z(rng.uniform(0, 360)) @ tilt @ _rotation_z(rng.uniform(0, 360)).T


def augment(
    points: np.ndarray,
    normals: np.ndarray,
    count: int,
    rng: np.random.Generator,
    partial_prob: float = 0.3,
    noise_max: float = 0.01,
) -> tuple[np.ndarray, np.ndarray]:
    """One training view of an object: rotation, tilt, uneven density, partiality, noise.

    Parameters
    ----------
    points, normals : (M, 3) ndarray
        Dense samples of the object (metres) and their normals.
    count : int
        Points in the returned view.
    rng : numpy.random.Generator
    partial_prob : float
        Probability of keeping only the side facing a random viewpoint.
    noise_max : float
        Upper bound of the Gaussian noise sigma, relative to the normalised radius 0.5.

    Returns
    -------
    points, normals : (count, 3) float32 ndarray
        Normalised to the sphere of radius 0.5 (then jittered by up to 0.05).
    """
    rot = _random_rotation(rng, 7.5)
    p = points @ rot.T
    n = normals @ rot.T
    weight = np.ones(len(p))
    if rng.random() < partial_prob:
        view = rng.normal(size=3)
        view[2] = abs(view[2])
        view /= np.linalg.norm(view)
        facing = n @ view > -0.05
        if facing.sum() > count // 4:
            weight = facing.astype(np.float64)
    if rng.random() < 0.5:
        # Uneven density: sensors sample near surfaces more densely.
        axis = rng.normal(size=3)
        ramp = p @ axis
        ramp = (ramp - ramp.min()) / max(np.ptp(ramp), 1e-9)
        weight = weight * (0.15 + ramp ** rng.uniform(0.5, 2.0))
    idx = rng.choice(len(p), size=count, replace=True, p=weight / weight.sum())
    p, n = p[idx], n[idx]
    p, _, _ = normalise(p)
    p = p + rng.normal(scale=rng.uniform(0.0, noise_max), size=p.shape)
    p = p + rng.normal(scale=0.05 / math.sqrt(3), size=3)
    return p.astype(np.float32), n.astype(np.float32)


# What the generator drew from before animals and vessels: benchmarks keep their scenes with it.
FURNITURE_MIX = (*FURNITURE, "random")


def make_pool(
    count: int,
    points_per_object: int,
    seed: int,
    categories: Sequence[str] | None = None,
    mix: Sequence[str] = CATEGORIES,
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Dense samples of ``count`` procedural objects for training or evaluation.

    Parameters
    ----------
    count : int
        Objects.
    points_per_object : int
        Samples per object.
    seed : int
        Seed of the generator (training and held-out sets use different seeds).
    categories : sequence of str, optional
        These categories in turn; otherwise each object's is drawn at random from ``mix``.
    mix : sequence of str
        Categories drawn from (random compositions twice as often); :data:`FURNITURE_MIX` gives
        the objects of the benchmarks' seeds as they were before the organic categories.

    Returns
    -------
    points, normals : (count, points_per_object, 3) float32 ndarray
    labels : list of str
        Category of each object.
    """
    rng = np.random.default_rng(seed)
    pts = np.empty((count, points_per_object, 3), np.float32)
    nrm = np.empty_like(pts)
    labels = []
    for k in range(count):
        cat = _random_category(rng, tuple(mix)) if categories is None else categories[k % len(categories)]
        pts[k], nrm[k] = sample_object(random_parts(rng, cat), points_per_object, rng)
        labels.append(cat)
    return pts, nrm, labels
