"""Fit quality of superquadric batches: nearest neighbours and the L2 Chamfer proxy.

The proxy (:func:`chamfer_proxy`) is what LM, growing, pruning and the choice between starts use
to judge a fit; it mirrors the evaluation protocol's L2 Chamfer distance (squared distances,
completeness weighted by each primitive's area) at a fraction of the cost. Everything here is
batched over objects, runs without gradients and works unchanged on a GPU: on a CPU the nearest
neighbours come from k-d trees (scipy), on a GPU from dense distance matrices.
"""

import numpy as np
import torch

from sq2img.decompose.fit import geometry
from sq2img.decompose.fit.primitives import PrimitiveBatch

PROXY_SAMPLES = 128


def mutual_nearest(
    points: torch.Tensor,
    samples: torch.Tensor,
    point_valid: torch.Tensor | None = None,
    sample_valid: torch.Tensor | None = None,
    budget: float = 2e7,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Nearest neighbours in both directions between points and samples, without gradients.

    On a CPU, one k-d tree per object and direction (scipy); elsewhere one dense float32 distance
    matrix per chunk of objects (about ``budget`` pairs) serves both directions. On a CPU the
    dense matrix's reductions with indices cost 7 times the trees (2048 points, 512 samples).

    Parameters
    ----------
    points : (B, N, 3) torch.Tensor
    samples : (B, M, 3) torch.Tensor
    point_valid : (B, N) bool torch.Tensor, optional
        False for points to ignore (each object needs at least one valid point).
    sample_valid : (B, M) bool torch.Tensor, optional
        False for samples to ignore (each object needs at least one valid sample).
    budget : float

    Returns
    -------
    to_sample : (B, N) torch.LongTensor
        Nearest valid sample of each point.
    to_sample_dist : (B, N) torch.Tensor
    to_point : (B, M) torch.LongTensor
        Nearest valid point of each valid sample (0 for ignored samples).
    to_point_dist : (B, M) torch.Tensor
        (+inf for ignored samples)
    """
    if points.device.type == "cpu":
        return _mutual_nearest_trees(points, samples, point_valid, sample_valid)
    return _mutual_nearest_dense(points, samples, point_valid, sample_valid, budget)


def _mutual_nearest_dense(points, samples, point_valid, sample_valid, budget=2e7):
    """:func:`mutual_nearest` by dense distance matrices, ``budget`` pairs at a time (any device)."""
    b, n, _ = points.shape
    m = samples.shape[1]
    step = max(1, int(budget // max(m * n, 1)))
    parts = []
    with torch.no_grad():
        for start in range(0, b, step):
            x = points[start : start + step].float()
            y = samples[start : start + step].float()
            x2, y2 = (x * x).sum(-1), (y * y).sum(-1)
            # |x - y|^2 = x^2 + y^2 - 2 x.y in one matrix for both reductions; ignored samples get
            # +inf through y^2, ignored points only for the reduction over points.
            y_term = y2 if sample_valid is None else y2.masked_fill(~sample_valid[start : start + step], float("inf"))
            d = torch.baddbmm(x2[:, :, None] + y_term[:, None, :], x, y.transpose(1, 2), alpha=-2.0)
            s_dist, s_idx = d.min(2)
            if point_valid is not None:
                d = d.masked_fill(~point_valid[start : start + step, :, None], float("inf"))
            p_dist, p_idx = d.min(1)
            parts.append((s_idx, s_dist.clamp_min(0.0).sqrt(), p_idx, p_dist.clamp_min(0.0).sqrt()))
    to_sample, to_sample_dist, to_point, to_point_dist = (torch.cat(x) for x in zip(*parts, strict=True))
    return to_sample, to_sample_dist.to(points.dtype), to_point, to_point_dist.to(points.dtype)


def _mutual_nearest_trees(points, samples, point_valid, sample_valid):
    """:func:`mutual_nearest` with scipy's k-d trees, object by object (CPU tensors)."""
    from scipy.spatial import cKDTree

    b, n, _ = points.shape
    m = samples.shape[1]
    x_all, y_all = _finite(points), _finite(samples)
    to_sample = np.zeros((b, n), dtype=np.int64)
    to_sample_dist = np.zeros((b, n))
    to_point = np.zeros((b, m), dtype=np.int64)
    to_point_dist = np.full((b, m), np.inf)
    for k in range(b):
        x, y = x_all[k], y_all[k]
        keep_x = np.arange(n) if point_valid is None else np.flatnonzero(point_valid[k].numpy())
        keep_y = np.arange(m) if sample_valid is None else np.flatnonzero(sample_valid[k].numpy())
        if not len(keep_x) or not len(keep_y):
            continue
        dist, index = cKDTree(y[keep_y]).query(x)
        to_sample[k], to_sample_dist[k] = keep_y[index], dist
        dist, index = cKDTree(x[keep_x]).query(y[keep_y])
        to_point[k, keep_y], to_point_dist[k, keep_y] = keep_x[index], dist
    dtype = points.dtype
    return (
        torch.from_numpy(to_sample),
        torch.from_numpy(to_sample_dist).to(dtype),
        torch.from_numpy(to_point),
        torch.from_numpy(to_point_dist).to(dtype),
    )


def primitive_distances(
    points: torch.Tensor, valid: torch.Tensor, samples: torch.Tensor, normals: torch.Tensor, budget: float = 2e7
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per object: each point's distance to each primitive (B, N, P) and each sample's to the cloud.

    A point's distance to a primitive is its distance to the tangent plane (unit ``normals``
    (B, P, K, 3)) of the primitive's nearest sample: exact on flat faces however sparse the
    samples, where the distance to the nearest sample grows with their spacing and so favours
    many small primitives over one large one (a flat object came out as 8 tiles). On a CPU one k-d
    tree per primitive (its samples) and one per cloud (1.6-2.7 times faster than the dense
    matrices); elsewhere dense matrices of about ``budget`` pairs.

    Returns
    -------
    point_to_prim : (B, N, P) torch.Tensor
        Distance from every point to every primitive.
    sample_to_cloud : (B, P, K) torch.Tensor
        Distance from every sample to the nearest valid point.
    """
    if points.device.type == "cpu":
        return _primitive_distances_trees(points, valid, samples, normals)
    return _primitive_distances_dense(points, valid, samples, normals, budget)


def _primitive_distances_dense(points, valid, samples, normals, budget=2e7):
    """:func:`primitive_distances` by dense distance matrices, ``budget`` pairs at a time (any device)."""
    b, p, k, _ = samples.shape
    n = points.shape[1]
    step = max(1, int(budget // max(n * p * k, 1)))
    to_prim, to_cloud = [], []
    with torch.no_grad():
        for start in range(0, b, step):
            x = points[start : start + step].float()
            y = samples[start : start + step].float().reshape(x.shape[0], p * k, 3)
            x2 = (x * x).sum(-1)
            # x^2 is constant along the sample axis and y^2 along the point axis: add them after
            # the reductions; invalid points get +inf through the small x^2 vector.
            cross = torch.baddbmm((y * y).sum(-1)[:, None, :], x, y.transpose(1, 2), alpha=-2.0)
            index = cross.reshape(-1, n, p, k).min(-1).indices  # nearest sample of each primitive, (b, N, P)
            chunk = slice(start, start + step)
            rows = torch.arange(index.shape[0], device=index.device)[:, None, None]
            cols = torch.arange(p, device=index.device)[None, None, :]
            offset = x[:, :, None, :] - samples[chunk].float()[rows, cols, index]
            to_prim.append((offset * normals[chunk].float()[rows, cols, index]).sum(-1).abs())
            x_term = x2.masked_fill(~valid[start : start + step], float("inf"))
            far = torch.baddbmm(x_term[:, :, None], x, y.transpose(1, 2), alpha=-2.0).amin(1)
            to_cloud.append((far + (y * y).sum(-1)).clamp_min(0).sqrt().reshape(-1, p, k))
    return torch.cat(to_prim).to(points.dtype), torch.cat(to_cloud).to(points.dtype)


def _primitive_distances_trees(points, valid, samples, normals):
    """:func:`primitive_distances` with scipy's k-d trees: one per primitive and one per cloud (CPU)."""
    from scipy.spatial import cKDTree

    b, p, k, _ = samples.shape
    n = points.shape[1]
    x_all, y_all, normals_all = _finite(points), _finite(samples), _finite(normals)
    to_prim = np.zeros((b, n, p))
    to_cloud = np.zeros((b, p * k))
    for obj in range(b):
        x, y = x_all[obj], y_all[obj]
        for j in range(p):
            _, index = cKDTree(y[j]).query(x)
            to_prim[obj, :, j] = np.abs(((x - y[j, index]) * normals_all[obj, j, index]).sum(-1))
        to_cloud[obj], _ = cKDTree(x[valid[obj].numpy()]).query(y.reshape(p * k, 3))
    return torch.from_numpy(to_prim).to(points.dtype), torch.from_numpy(to_cloud.reshape(b, p, k)).to(points.dtype)


def proxy_from_distances(
    point_to_prim: torch.Tensor,
    sample_to_cloud: torch.Tensor,
    area: torch.Tensor,
    valid: torch.Tensor,
    active: torch.Tensor,
) -> torch.Tensor:
    """Area-weighted two-sided squared-distance (L2) Chamfer proxy (B,) of the primitives in ``active`` (B, P).

    Squared distances, like the L2 Chamfer of the evaluation and the least squares LM minimises: a
    mean of plain distances prefers fits that miss a few parts badly to fits that are slightly off
    everywhere, which is the wrong choice for L2.
    """
    validf = valid.to(point_to_prim.dtype)
    acc = point_to_prim.masked_fill(~active[:, None, :], float("inf")).amin(-1)
    acc = (torch.nan_to_num(acc**2, posinf=1e3) * validf).sum(-1) / validf.sum(-1).clamp_min(1)
    weight = area * active
    comp = ((sample_to_cloud**2).mean(-1) * weight).sum(-1) / weight.sum(-1).clamp_min(1e-12)
    return torch.nan_to_num(0.5 * (acc + comp), nan=float("inf"))


def samples_and_normals(
    scale: torch.Tensor,
    exponents: torch.Tensor,
    rotation: torch.Tensor,
    translation: torch.Tensor,
    directions: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """World surface samples (B, P, K, 3) of every primitive and their unit outward normals (B, P, K, 3)."""
    local = geometry.project_directions(directions, scale, exponents)
    normals = geometry.surface_normals(local, scale[..., None, :], exponents[..., None, :])
    normals = normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    world_normals = torch.einsum("...pij,...pkj->...pki", rotation, normals)
    return geometry.to_world(local, rotation, translation), world_normals


def fit_distances(
    points: torch.Tensor,
    primitives: PrimitiveBatch,
    valid: torch.Tensor | None = None,
    directions: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """What the Chamfer proxy needs: point-to-primitive (B, N, P) and sample-to-cloud (B, P, K)
    distances (:func:`primitive_distances`) and each primitive's surface area (B, P).

    Parameters
    ----------
    points : (B, N, 3) torch.Tensor
    primitives : sq2img.decompose.fit.primitives.PrimitiveBatch
    valid : (B, N) bool torch.Tensor, optional
    directions : (K, 3) torch.Tensor, optional
        Sampling directions (default: :data:`PROXY_SAMPLES` Fibonacci directions).
    """
    valid = _valid(points, valid)
    directions = _directions(points, directions)
    samples, normals = samples_and_normals(*primitives.params, directions)
    point_to_prim, sample_to_cloud = primitive_distances(points, valid, samples, normals)
    return point_to_prim, sample_to_cloud, geometry.surface_area(primitives.scale, primitives.exponents)


def chamfer_proxy(
    points: torch.Tensor,
    primitives: PrimitiveBatch,
    valid: torch.Tensor | None = None,
    directions: torch.Tensor | None = None,
    active: torch.Tensor | None = None,
) -> torch.Tensor:
    """Two-sided L2 Chamfer proxy (B,) between points and the active primitives.

    Accuracy is the mean squared distance from the points to the primitives (the tangent plane of
    the nearest sample, see :func:`primitive_distances`); completeness is each primitive's mean
    squared sample-to-cloud distance weighted by its surface area, like the evaluation protocol's
    area-uniform sampling of the primitives' meshes.

    Parameters
    ----------
    points : (B, N, 3) torch.Tensor
        Normalised points.
    primitives : sq2img.decompose.fit.primitives.PrimitiveBatch
    valid : (B, N) bool torch.Tensor, optional
        False for padding points.
    directions : (K, 3) torch.Tensor, optional
        Sampling directions (default: :data:`PROXY_SAMPLES` Fibonacci directions).
    active : (B, P) bool torch.Tensor, optional
        Primitives to score (default ``primitives.active``).
    """
    valid = _valid(points, valid)
    distances = fit_distances(points, primitives, valid, directions)
    return proxy_from_distances(*distances, valid, primitives.active if active is None else active)


def _finite(tensor):
    """A float64 numpy copy with non-finite values (samples of degenerate primitives) moved far away."""
    return np.nan_to_num(tensor.detach().double().numpy(), nan=1e6, posinf=1e6, neginf=-1e6)


def _valid(points, valid):
    return torch.ones(points.shape[:2], dtype=torch.bool, device=points.device) if valid is None else valid


def _directions(points, directions):
    if directions is None:
        return geometry.fibonacci_directions(PROXY_SAMPLES, device=points.device, dtype=points.dtype)
    return directions
