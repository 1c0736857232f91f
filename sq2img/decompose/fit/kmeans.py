"""k-means starts, batched in torch: each cluster of an object's points becomes one superquadric.

All objects and all cluster counts are clustered at once: rows of (object, k) pairs share one
k-means++ seeding and one Lloyd loop over padded centroids (centroids beyond a row's ``k`` are
masked), so a batch of objects costs a few batched distance matrices instead of one scikit-learn
call per object and per ``k``. Each cluster then becomes a superquadric aligned with its principal
axes, centred on the middle of its extent, with half extents (2nd-98th percentile) as scale and
exponents (0.5, 0.5), the optimisation-only baseline's start.
"""

import math
from collections.abc import Sequence

import numpy as np
import torch

from sq2img.decompose.fit.primitives import PrimitiveBatch

_MIN_SCALE = 0.01


def _distances(points, centres, penalty):
    """Squared distances (R, N, K) from points (R, N, 3) to centres (R, K, 3), plus ``penalty`` (R, K)
    (+inf for masked centres)."""
    return torch.cdist(points, centres).square() + penalty[:, None, :]


def _row_uniforms(row_seeds, width, trials):
    """Uniform draws (R, width, 1 + trials) in [0, 1) of every row, each from its own seed (R,)
    (so a row draws the same whatever the other rows are)."""
    draws = [np.random.default_rng(int(s)).random((width, 1 + trials)) for s in row_seeds.tolist()]
    return torch.as_tensor(np.stack(draws))


def _drawn(weight, uniforms):
    """Indices (R, T) drawn with probability proportional to ``weight`` (R, N) by the inverse of its
    cumulative sum at ``uniforms`` (R, T)."""
    cumulative = weight.double().cumsum(1)
    target = uniforms.to(cumulative) * cumulative[:, -1:]
    return torch.searchsorted(cumulative, target, right=True).clamp_max(weight.shape[1] - 1)


def _seed_centres(points, ks, generator, row_seeds=None):
    """Greedy k-means++ seeding (as scikit-learn's): (R, K, 3) centres for rows of ``ks`` (R,) clusters.

    Each new centre is the best, by the resulting sum of squared distances, of ``2 + log(K)``
    points drawn with probability proportional to their squared distance to the nearest centre
    so far (a row whose points all coincide with its centres draws uniformly). The draws come from
    ``generator``, or with ``row_seeds`` (R,) from each row's own seed.
    """
    r, n, _ = points.shape
    width = int(ks.max())
    trials = 2 + int(math.log(width))
    rows = torch.arange(r, device=points.device)
    centres = points.new_zeros(r, width, 3)
    if row_seeds is None:
        first = torch.randint(n, (r,), generator=generator, device=points.device)
    else:
        uniforms = _row_uniforms(row_seeds, width, trials).to(points.device)
        first = (uniforms[:, 0, 0] * n).long().clamp_max(n - 1)
    centres[:, 0] = points[rows, first]
    d2 = (points - centres[:, :1]).square().sum(-1)
    for c in range(1, width):
        weight = torch.where(d2.sum(1, keepdim=True) > 0, d2, torch.ones_like(d2))
        if row_seeds is None:
            picks = torch.multinomial(weight, trials, replacement=True, generator=generator)  # (R, T)
        else:
            picks = _drawn(weight, uniforms[:, c, 1:])
        candidates = points[rows[:, None], picks]  # (R, T, 3)
        trial = torch.minimum(d2[:, None, :], torch.cdist(candidates, points).square())  # (R, T, N)
        best = trial.sum(-1).min(1).indices
        centres[:, c] = candidates[rows, best]
        d2 = trial[rows, best]
    return centres


def kmeans_labels(
    points: torch.Tensor,
    ks: torch.Tensor,
    seed: int = 0,
    iterations: int = 30,
    restarts: int = 3,
    row_seeds: torch.Tensor | None = None,
) -> torch.Tensor:
    """Cluster labels of every row: the best (lowest sum of squared distances) of ``restarts`` runs.

    Parameters
    ----------
    points : (R, N, 3) torch.Tensor
    ks : (R,) torch.LongTensor
        Clusters of each row (at least 1).
    seed : int
    iterations : int
        Lloyd iterations at most (a row stops when none of its labels changes).
    restarts : int
        Independent seedings per row, run in the same batch.
    row_seeds : (R,) torch.LongTensor, optional
        A seed per row (with ``seed`` and the restart): each row's labels then depend on its own
        points and seed only, not on the other rows; without it one generator seeded by ``seed``
        draws for all rows.

    Returns
    -------
    (R, N) torch.LongTensor
        Labels in ``[0, ks[row])``; a cluster may end up empty.
    """
    r = points.shape[0]
    generator = torch.Generator(device=points.device).manual_seed(seed)
    points, ks = points.repeat(restarts, 1, 1), ks.repeat(restarts)
    if row_seeds is not None:  # one stream per (seed, row seed, restart)
        restart = torch.arange(restarts).repeat_interleave(r)
        row_seeds = (row_seeds.long().repeat(restarts) * 1000003 + restart * 7919 + seed) % (2**63 - 1)
    width = int(ks.max())
    valid = torch.arange(width, device=points.device)[None, :] < ks[:, None]
    penalty = torch.zeros(valid.shape, dtype=points.dtype, device=points.device).masked_fill(~valid, float("inf"))
    centres = _seed_centres(points, ks, generator, row_seeds)
    distances = _distances(points, centres, penalty)
    labels = distances.min(-1).indices  # as argmin(-1), faster on a CPU
    # Lloyd iterations on the rows whose labels still change: a row whose labels stayed the same
    # would only recompute the same centres (half the rows settle in 16 of the 30 iterations).
    moving = torch.arange(points.shape[0], device=points.device)
    for _ in range(iterations):
        if not len(moving):
            break
        part, label, centre = points[moving], labels[moving], centres[moving]
        counts = part.new_zeros(label.shape[0], width).scatter_add_(1, label, torch.ones_like(part[..., 0]))
        sums = part.new_zeros(centre.shape).scatter_add_(1, label[..., None].expand(-1, -1, 3), part)
        centre = torch.where(counts[..., None] > 0, sums / counts.clamp_min(1)[..., None], centre)
        distance = _distances(part, centre, penalty[moving])
        new = distance.min(-1).indices
        centres[moving], distances[moving], labels[moving] = centre, distance, new
        moving = moving[(new != label).any(1)]
    inertia = distances.amin(-1).sum(-1).reshape(restarts, r)
    best = inertia.argmin(0) * r + torch.arange(r, device=points.device)
    return labels[best]


def _cluster_primitives(points, labels, width, frames=None, exponent=0.5):
    """Principal-box superquadrics of the clusters: PrimitiveBatch (R, width), active where non-empty.

    ``frames`` (R, 3, 3), when given, are the axes of every cluster of a row (the object's own box
    frame) instead of each cluster's principal axes; ``exponent`` is the starts' shape exponent.
    """
    r, n, _ = points.shape
    dtype = points.dtype
    one_hot = torch.nn.functional.one_hot(labels, width).to(dtype)  # (R, N, K)
    counts = one_hot.sum(1)  # (R, K)
    mean = torch.einsum("rnk,rnd->rkd", one_hot, points) / counts.clamp_min(1)[..., None]
    centred = points[:, None, :, :] - mean[:, :, None, :]  # (R, K, N, 3)
    member = one_hot.transpose(1, 2)  # (R, K, N)
    if frames is None:
        covariance = torch.einsum("rkn,rkni,rknj->rkij", member, centred, centred)
        _, vectors = torch.linalg.eigh(covariance.double())  # ascending eigenvalues
        rotation = vectors.flip(-1).to(dtype)  # principal axis first, like the SVD's V
        # Clusters of at most two points have no stable axes.
        eye = torch.eye(3, dtype=dtype, device=points.device)
        rotation = torch.where((counts > 2)[..., None, None], rotation, eye)
        flip = (torch.linalg.det(rotation) < 0)[..., None, None]
        rotation = torch.cat([rotation[..., :2], torch.where(flip, -rotation[..., 2:], rotation[..., 2:])], -1)
    else:
        rotation = frames.to(dtype)[:, None].expand(-1, width, -1, -1).contiguous()
    local = torch.einsum("rkni,rkij->rknj", centred, rotation)
    local = local.masked_fill(member[..., None] == 0, float("nan"))
    q = torch.tensor([0.02, 0.98], dtype=dtype, device=points.device)
    low, high = torch.nanquantile(local, q, dim=2)  # (R, K, 3) each
    active = counts > 0
    low, high = torch.nan_to_num(low), torch.nan_to_num(high)
    scale = (0.5 * (high - low)).clamp_min(_MIN_SCALE)
    translation = mean + torch.einsum("rkij,rkj->rki", rotation, 0.5 * (high + low))
    return PrimitiveBatch(
        scale,
        torch.full((r, width, 2), exponent, dtype=dtype, device=points.device),
        rotation,
        translation,
        active,
        active.to(dtype),
        one_hot,
    )


def _distinct_points(points, decimals=6):
    """Distinct points of every object (coordinates rounded to ``decimals``), (B,) long."""
    # Normalised coordinates lie in [-1, 1]: shifted to [0, 2 * 10**decimals] they pack into one int64.
    span = 2 * 10**decimals + 1
    q = (torch.round(points.double() * 10**decimals) + 10**decimals).clamp(0, span - 1).long()
    key = torch.sort((q[..., 0] * span + q[..., 1]) * span + q[..., 2], dim=1).values
    return 1 + (key[:, 1:] != key[:, :-1]).sum(1)


def kmeans_starts(
    batch: torch.Tensor,
    ks: Sequence[int],
    seed: int = 0,
    frames: torch.Tensor | None = None,
    exponent: float = 0.5,
    restarts: int = 3,
    object_seeds: torch.Tensor | None = None,
) -> list[PrimitiveBatch]:
    """k-means starts of every object of ``batch`` for every cluster count in ``ks``.

    Parameters
    ----------
    batch : (B, N, 3) torch.Tensor
        Normalised points.
    ks : sequence of int
        Cluster counts (each capped by the object's number of distinct points).
    seed : int
    frames : (B, 3, 3) torch.Tensor, optional
        Axes of every cluster of each object (default: each cluster's principal axes).
    exponent : float
        Shape exponents of the starts.
    restarts : int
        Independent k-means seedings per object and ``k`` (the best is kept).
    object_seeds : (B,) torch.LongTensor, optional
        A seed per object (e.g. from its points): each object's starts then do not depend on the
        other objects of the batch (:func:`kmeans_labels`' ``row_seeds``).

    Returns
    -------
    list of PrimitiveBatch
        One per entry of ``ks``, of width ``k``: the non-empty clusters active (existence 1), the
        one-hot ``assignment`` (B, N, k) of the points to them.
    """
    ks = [max(1, int(k)) for k in ks]
    b = batch.shape[0]
    distinct = _distinct_points(batch)
    row_k = torch.cat([torch.minimum(distinct, torch.full_like(distinct, k)) for k in ks])
    points = batch.repeat(len(ks), 1, 1)
    row_seeds = None
    if object_seeds is not None:
        row_seeds = torch.cat([torch.as_tensor(object_seeds).long() * 31 + k for k in ks])
    labels = kmeans_labels(points, row_k, seed, restarts=restarts, row_seeds=row_seeds)
    width = max(ks)
    if frames is not None:
        frames = frames.repeat(len(ks), 1, 1)
    starts = _cluster_primitives(points, labels, width, frames, exponent)
    out = []
    for index, k in enumerate(ks):
        rows = torch.arange(index * b, (index + 1) * b)
        part = starts.select(rows)
        out.append(
            part.replace(
                scale=part.scale[:, :k],
                exponents=part.exponents[:, :k],
                rotation=part.rotation[:, :k],
                translation=part.translation[:, :k],
                active=part.active[:, :k],
                existence=part.existence[:, :k],
                assignment=part.assignment[:, :, :k],
            )
        )
    return out


def kmeans_initialisation(points: torch.Tensor, k: int, seed: int = 0) -> PrimitiveBatch:
    """The k-means start of one object, ``points`` (N, 3): a PrimitiveBatch of one object."""
    return kmeans_starts(points[None], [k], seed)[0]
