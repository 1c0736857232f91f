"""GL-free rendering: rays root-found against the superquadrics' inside-outside functions (torch).

Along a ray ``x(t) = o + t d`` (in a primitive's local frame) the function
``h(t) = (e1 / 2) log F(x(t))`` is the log of the superquadric's gauge ``F^(e1/2)``, which is a norm
for exponents <= 2; so ``h`` is unimodal along the ray and negative exactly inside. Each
ray-primitive pair is clipped to the primitive's bounding box, sampled coarsely to bracket the first
sign change (a golden-section search for the minimum catches grazing rays between samples), then
refined by the Illinois method. The ray direction has unit z-depth in camera space, so the root
``t`` is the z-depth.

Only pairs whose ray falls inside the primitive's projected bounding box are evaluated, and they
are processed in chunks so memory stays bounded. Exponents above 2 (non-convex shapes) are
handled by the coarse sampling alone and may miss features thinner than the sample spacing.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from ..scene import SceneObject

SAMPLES = 8  # coarse samples per ray-primitive pair
GOLDEN_STEPS = 24
ROOT_STEPS = 12  # Illinois steps: float32 depths equal those of 40 steps
CHUNK = 1 << 17  # ray-primitive pairs per batch
_INV_PHI = (5**0.5 - 1) / 2
_TINY = 1e-12  # floor of |x| / scale before the log, as in sq2img.decompose.fit.geometry


def _gauge_log(points, scale, exponents):
    """``(e1 / 2) log F``: negative inside, 0 on the surface, positive outside; (..., 3) -> (...).

    F as in :func:`sq2img.decompose.fit.geometry.log_inside_outside` (Eq. 1, in log space so small
    exponents cannot overflow), written with pairwise ``logaddexp``: this is the ray caster's inner
    loop, and that is about twice as fast as stacking for ``logsumexp``.
    """
    e1, e2 = exponents[..., 0], exponents[..., 1]
    logs = torch.log((points.abs() / scale).clamp_min(_TINY))
    xy = torch.logaddexp(logs[..., 0] * (2.0 / e2), logs[..., 1] * (2.0 / e2))
    return 0.5 * e1 * torch.logaddexp(xy * (e2 / e1), logs[..., 2] * (2.0 / e1))


def _primitive_arrays(objects, dtype, device):
    prims = [(index, p) for index, obj in enumerate(objects, start=1) for p in obj.primitives]
    as_tensor = lambda values: torch.as_tensor(np.asarray(values, dtype=np.float64), dtype=dtype, device=device)  # noqa: E731
    return {
        "scale": as_tensor([p.scale for _, p in prims]),
        "exponents": as_tensor([p.exponents for _, p in prims]),
        "rotation": as_tensor(np.stack([p.rotation_matrix for _, p in prims])),
        "translation": as_tensor([p.translation for _, p in prims]),
        "object": torch.tensor([i for i, _ in prims], dtype=torch.int64, device=device),
    }


def _screen_rects(prims, world_to_camera, K, width, height, near):
    """Pixel rectangles ``(P, 4)`` int (x0, x1, y0, y1), half-open, covering each primitive's box."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    scale = prims["scale"].cpu().double().numpy()
    rotation = prims["rotation"].cpu().double().numpy()
    translation = prims["translation"].cpu().double().numpy()
    corners = np.einsum("pij,pkj->pki", rotation, signs[None] * scale[:, None]) + translation[:, None]
    cam = corners @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    depth = -cam[..., 2]
    rects = np.tile(np.array([0, width, 0, height]), (len(scale), 1))
    in_front = depth.min(axis=1) > near
    safe = np.where(depth > 0, depth, 1.0)
    u = K[0, 0] * cam[..., 0] / safe + K[0, 2]
    v = -K[1, 1] * cam[..., 1] / safe + K[1, 2]
    projected = np.stack(
        [np.floor(u.min(1)) - 1, np.ceil(u.max(1)) + 1, np.floor(v.min(1)) - 1, np.ceil(v.max(1)) + 1], axis=1
    )
    projected = np.clip(projected, 0, [width, width, height, height]).astype(np.int64)
    rects[in_front] = projected[in_front]
    behind = depth.max(axis=1) <= near  # wholly behind the near plane: nothing to draw
    rects[behind] = 0
    return rects


def _pairs(rects, width, device):
    """Ray indices and primitive indices of every (pixel in rect, primitive) pair."""
    rays, owners = [], []
    for index, (x0, x1, y0, y1) in enumerate(rects):
        if x1 <= x0 or y1 <= y0:
            continue
        cols = torch.arange(x0, x1, device=device)
        rows = torch.arange(y0, y1, device=device)
        rays.append((rows[:, None] * width + cols[None, :]).reshape(-1))
        owners.append(torch.full((rays[-1].numel(),), index, dtype=torch.int64, device=device))
    if not rays:
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        return empty, empty
    return torch.cat(rays), torch.cat(owners)


def _slab(origin, direction, half):
    """Entry and exit ``t`` of rays (N, 3) through boxes ``|x| <= half`` (N, 3); exit < entry when missed."""
    safe = torch.where(direction.abs() < 1e-30, torch.full_like(direction, 1e-30), direction)
    t_a = (-half - origin) / safe
    t_b = (half - origin) / safe
    return torch.minimum(t_a, t_b).amax(-1), torch.maximum(t_a, t_b).amin(-1)


def _first_hits(origin, direction, scale, exponents, t0, t1):
    """First root ``t`` of the gauge along each ray on [t0, t1]; ``inf`` where the ray misses.

    Parameters are (N, 3) local origins and directions, (N, 3) scales, (N, 2) exponents, (N,) bounds.
    """
    steps = torch.linspace(0.0, 1.0, SAMPLES + 1, dtype=origin.dtype, device=origin.device)
    ts = t0[:, None] + (t1 - t0)[:, None] * steps  # (N, S+1)
    h = _gauge_log(origin[:, None] + ts[..., None] * direction[:, None], scale[:, None], exponents[:, None])
    inside = h < 0
    hit = inside.any(-1)
    first = torch.where(hit, inside.to(torch.int8).argmax(-1), torch.zeros_like(t0, dtype=torch.int64))
    # a primitive that contains the ray's start is skipped (a rasteriser culls its back faces)
    hit &= first > 0
    lo = ts.gather(1, (first - 1).clamp_min(0)[:, None])[:, 0]
    hi = ts.gather(1, first[:, None])[:, 0]
    h_lo = h.gather(1, (first - 1).clamp_min(0)[:, None])[:, 0]
    h_hi = h.gather(1, first[:, None])[:, 0]

    # rays with no inside sample can still graze the surface between samples, but only where the
    # gauge (a norm with Lipschitz constant 1 / min(scale)) comes within one sample step of 1
    step = (t1 - t0) / SAMPLES * direction.norm(dim=-1) / scale.amin(-1)
    graze = ~inside.any(-1) & (h.amin(-1) < torch.log1p(step))
    if graze.any():
        g = graze.nonzero()[:, 0]
        m = h[g].argmin(-1)
        a = ts[g].gather(1, (m - 1).clamp_min(0)[:, None])[:, 0]
        b = ts[g].gather(1, (m + 1).clamp_max(SAMPLES)[:, None])[:, 0]
        t_min, h_min = _golden_minimum(origin[g], direction[g], scale[g], exponents[g], a, b)
        found = h_min < 0
        hit[g] = found
        h_a = h[g].gather(1, (m - 1).clamp_min(0)[:, None])[:, 0]
        lo[g], h_lo[g] = torch.where(found, a, lo[g]), torch.where(found, h_a, h_lo[g])
        hi[g], h_hi[g] = torch.where(found, t_min, hi[g]), torch.where(found, h_min, h_hi[g])

    roots = torch.full_like(t0, float("inf"))
    k = hit.nonzero()[:, 0]
    roots[k] = _illinois(origin[k], direction[k], scale[k], exponents[k], lo[k], hi[k], h_lo[k], h_hi[k])
    return roots


def _golden_minimum(origin, direction, scale, exponents, a, b):
    def h(t):
        return _gauge_log(origin + t[:, None] * direction, scale, exponents)

    c, d = b - _INV_PHI * (b - a), a + _INV_PHI * (b - a)
    hc, hd = h(c), h(d)
    for _ in range(GOLDEN_STEPS):
        left = hc < hd
        a, b = torch.where(left, a, c), torch.where(left, d, b)
        c, d = b - _INV_PHI * (b - a), a + _INV_PHI * (b - a)
        hc, hd = h(c), h(d)
    t = torch.where(hc < hd, c, d)
    return t, torch.minimum(hc, hd)


def _illinois(origin, direction, scale, exponents, lo, hi, h_lo, h_hi):
    """Root of the gauge on brackets [lo, hi] with ``h_lo >= 0 > h_hi``, by the Illinois method.

    Regula falsi keeps the bracket, so it cannot diverge; halving the value at an end that is kept
    twice in a row (Illinois) makes it converge superlinearly, in about 10 steps where bisection
    needs 30 or more.
    """
    kept = torch.zeros_like(lo, dtype=torch.int8)  # +1: lo was kept last step, -1: hi was
    for _ in range(ROOT_STEPS):
        t = hi - h_hi * (hi - lo) / (h_hi - h_lo)
        t = torch.where((t > lo) & (t < hi), t, 0.5 * (lo + hi))  # also catches 0/0 once converged
        h_t = _gauge_log(origin + t[:, None] * direction, scale, exponents)
        inside = h_t < 0
        h_lo = torch.where(inside & (kept == 1), 0.5 * h_lo, h_lo)
        h_hi = torch.where(~inside & (kept == -1), 0.5 * h_hi, h_hi)
        lo, h_lo = torch.where(inside, lo, t), torch.where(inside, h_lo, h_t)
        hi, h_hi = torch.where(inside, t, hi), torch.where(inside, h_t, h_hi)
        kept = torch.where(inside, 1, -1).to(torch.int8)
    t = hi - h_hi * (hi - lo) / (h_hi - h_lo)
    return torch.where((t >= lo) & (t <= hi), t, 0.5 * (lo + hi))


class RaycastBackend:
    """Renders depth, instances and a shaded preview without OpenGL.

    Parameters
    ----------
    device : str or torch.device
    dtype : torch.dtype, optional
        float64 by default (the ray caster is the reference the GL backends are tested against).
    """

    def __init__(self, device: str | torch.device = "cpu", dtype: torch.dtype | None = None) -> None:
        self.device = torch.device(device)
        self.dtype = dtype or torch.float64

    @torch.no_grad()
    def render(
        self,
        objects: Sequence[SceneObject],
        colors: Sequence[ArrayLike],
        pose: np.ndarray,
        K: np.ndarray,
        width: int,
        height: int,
        near: float,
        far: float,
        preview: bool = True,
        normals: bool = True,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Same contract as :meth:`sq2img.render.gl.GLBackend.render`."""
        dtype, device = self.dtype, self.device
        prims = _primitive_arrays(objects, dtype, device)
        pose = np.asarray(pose, dtype=np.float64)
        rects = _screen_rects(prims, np.linalg.inv(pose), K, width, height, near)
        ray_index, prim_index = _pairs(rects, width, device)
        directions = _ray_directions(pose, K, width, height, dtype, device)  # (H*W, 3), unit z-depth
        eye = torch.as_tensor(pose[:3, 3], dtype=dtype, device=device)

        depth = torch.full((width * height,), float("inf"), dtype=dtype, device=device)
        owner = torch.full((width * height,), -1, dtype=torch.int64, device=device)
        for start in range(0, ray_index.numel(), CHUNK):
            rays, owners = ray_index[start : start + CHUNK], prim_index[start : start + CHUNK]
            t, keep = self._hit_chunk(prims, eye, directions[rays], owners, near, far)
            rays, owners, t = rays[keep], owners[keep], t[keep]
            if not t.numel():
                continue
            depth.scatter_reduce_(0, rays, t, reduce="amin")
            winner = t <= depth[rays]
            owner[rays[winner]] = owners[winner]

        hit = torch.isfinite(depth)
        instances = torch.where(hit, prims["object"][owner.clamp_min(0)], torch.zeros_like(owner))
        rays = hit.nonzero()[:, 0]
        if normals or preview:
            world_normals = _surface_normals(prims, eye + depth[rays, None] * directions[rays], owner[rays])
        camera_normals: np.ndarray | None = None
        if normals:
            rotation = torch.as_tensor(pose[:3, :3], dtype=dtype, device=device)
            opencv = torch.tensor([1.0, -1.0, -1.0], dtype=dtype, device=device)
            normal_rows = torch.zeros((width * height, 3), dtype=dtype, device=device)
            normal_rows[rays] = (world_normals @ rotation) * opencv
            camera_normals = normal_rows.reshape(height, width, 3).cpu().numpy().astype(np.float32)
        color = None
        if preview:
            shaded = self._shade(prims, directions, rays, owner, world_normals, colors, pose)
            color = shaded.reshape(height, width, 3).cpu().numpy()
        depth = torch.where(hit, depth, torch.zeros_like(depth)).reshape(height, width)
        index_map = instances.reshape(height, width).cpu().numpy().astype(np.uint16)
        return depth.cpu().numpy().astype(np.float32), index_map, camera_normals, color

    def _hit_chunk(self, prims, eye, directions, owners, near, far):
        rotation = prims["rotation"][owners]
        origin = torch.einsum("nji,j->ni", rotation, eye) - torch.einsum(
            "nji,nj->ni", rotation, prims["translation"][owners]
        )
        direction = torch.einsum("nji,nj->ni", rotation, directions)
        scale = prims["scale"][owners]
        t0, t1 = _slab(origin, direction, scale * (1 + 1e-6))
        t0 = t0.clamp_min(near)
        t1 = t1.clamp_max(far)
        keep = t1 > t0
        t = _first_hits(
            origin[keep], direction[keep], scale[keep], prims["exponents"][owners][keep], t0[keep], t1[keep]
        )
        full = torch.full_like(t0, float("inf"))
        full[keep] = t
        return full, torch.isfinite(full)

    def _shade(self, prims, directions, rays, owner, normal, colors, pose):
        """Lambert shading of the hit ``rays`` with world ``normal``: a head light and a light from above, on white."""
        dtype, device = directions.dtype, directions.device
        out = torch.full((directions.shape[0], 3), 255, dtype=torch.uint8, device=device)
        if not rays.numel():
            return out
        view = -directions[rays] / directions[rays].norm(dim=-1, keepdim=True)
        normal = torch.where((normal * view).sum(-1, keepdim=True) < 0, -normal, normal)
        head = torch.as_tensor(pose[:3, 2] + 0.35 * pose[:3, 1], dtype=dtype, device=device)
        top = torch.as_tensor([0.0, 0.0, 1.0], dtype=dtype, device=device)
        light = 0.45 + 0.45 * (normal @ (head / head.norm())).clamp_min(0) + 0.25 * (normal @ top).clamp_min(0)
        palette = torch.as_tensor(np.asarray(colors, dtype=np.float64), dtype=dtype, device=device)
        rgb = palette[prims["object"][owner[rays]] - 1] * light[:, None]
        out[rays] = (rgb.clamp(0, 1) * 255).round().to(torch.uint8)
        return out

    def close(self) -> None:
        """Nothing to release."""


def _surface_normals(prims, points, owners):
    """Unit outward world normals (N, 3) at world ``points`` (N, 3) on primitives ``owners`` (N,).

    The gradient of the gauge, by autograd: an independent route from the closed form the GL
    shader evaluates, so the backends' agreement tests both.
    """
    if not owners.numel():
        return points.new_zeros((0, 3))
    rotation = prims["rotation"][owners]
    local = torch.einsum("nji,nj->ni", rotation, points - prims["translation"][owners])
    with torch.enable_grad():
        local = local.detach().requires_grad_(True)
        _gauge_log(local, prims["scale"][owners], prims["exponents"][owners]).sum().backward()
    normal = torch.einsum("nij,nj->ni", rotation, local.grad)
    return normal / normal.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def _ray_directions(pose, K, width, height, dtype, device):
    """World directions (H*W, 3) through pixel centres, scaled so the camera-space z-depth is 1."""
    u = torch.arange(width, dtype=dtype, device=device) + 0.5
    v = torch.arange(height, dtype=dtype, device=device) + 0.5
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    camera = torch.stack([(uu - K[0, 2]) / K[0, 0], -(vv - K[1, 2]) / K[1, 1], -torch.ones_like(uu)], -1)
    rotation = torch.as_tensor(pose[:3, :3], dtype=dtype, device=device)
    return (camera.reshape(-1, 3) @ rotation.T).contiguous()
