"""Changing how many primitives a fit has: growing them where the fit is poor, pruning unneeded ones.

Both alternate structural changes with short batched Levenberg-Marquardt runs
(:func:`sq2img.decompose.refine.levenberg_marquardt`) and judge every change with the L2 Chamfer
proxy of :mod:`sq2img.decompose.refine`, so a round that makes an object worse is not kept.
"""

import torch

from sq2img.decompose import geometry
from sq2img.decompose.refine import (
    _primitive_distances,
    _proxy_from_distances,
    chamfer_proxy,
    fit_distances,
    levenberg_marquardt,
    samples_and_normals,
)


def removal_costs(points, valid, scale, exponents, rotation, translation, active, directions):
    """Chamfer proxy of every object without each one of its primitives.

    Returns
    -------
    current : (B,) torch.Tensor
        Proxy with all active primitives.
    without : (B, P) torch.Tensor
        Proxy after removing primitive ``j``; ``inf`` for inactive primitives and for the last
        primitive of an object.
    """
    distances = fit_distances(points, valid, scale, exponents, rotation, translation, directions)
    current = _proxy_from_distances(*distances, valid, active)
    p = active.shape[1]
    without = []
    for j in range(p):
        trial = active.clone()
        trial[:, j] = False
        cost = _proxy_from_distances(*distances, valid, trial)
        without.append(torch.where(active[:, j] & (trial.sum(1) > 0), cost, torch.full_like(cost, float("inf"))))
    return current, torch.stack(without, 1)


def prune(
    points,
    scale,
    exponents,
    rotation,
    translation,
    active,
    valid=None,
    max_primitives=None,
    tolerance=0.02,
    iterations=4,
    dtype=torch.float64,
):
    """Greedily remove primitives that the fit does not need, re-refining after each removal.

    At each round every object drops the primitive whose removal raises its Chamfer proxy least,
    if the rise is below ``tolerance`` (relative) or the object still has more than
    ``max_primitives``; a few LM iterations then let the remaining primitives take over.

    Parameters
    ----------
    points, scale, exponents, rotation, translation, active, valid
        As for :func:`levenberg_marquardt`.
    max_primitives : int, optional
        Hard cap per object.
    tolerance : float
        Accepted relative increase of the proxy for one removal.
    iterations : int
        LM iterations after each removal round.
    dtype : torch.dtype
        LM precision.

    Returns
    -------
    dict
        As :func:`levenberg_marquardt`.
    """
    b, n, _ = points.shape
    valid = torch.ones(b, n, dtype=torch.bool, device=points.device) if valid is None else valid
    directions = geometry.fibonacci_directions(128, device=points.device, dtype=points.dtype)
    params = [scale, exponents, rotation, translation]
    active = active.clone()
    out = None
    for _ in range(active.shape[1]):
        current, without = removal_costs(points, valid, *params, active, directions)
        best, index = without.min(1)
        over = active.sum(1) > (max_primitives if max_primitives is not None else active.shape[1])
        remove = torch.isfinite(best) & ((best <= current * (1 + tolerance)) | over)
        if not remove.any():
            break
        active[remove, index[remove]] = False
        out = levenberg_marquardt(points, *params, active, valid=valid, iterations=iterations, dtype=dtype)
        params = [out[k] for k in ("scale", "exponents", "rotation", "translation")]
        active = out["active"]
    if out is None:
        out = dict(zip(("scale", "exponents", "rotation", "translation"), params, strict=True))
        out["active"] = active
        out["chamfer_end"] = current
    return out


def box_initialisation(points):
    """A superquadric on the principal axes of ``points`` (M, 3), spanning their 2-98% extent.

    Returns
    -------
    scale (3,), exponents (2,), rotation (3, 3), translation (3,) : torch.Tensor
    """
    mean = points.mean(0)
    centred = points - mean
    if len(points) >= 3:
        _, _, vh = torch.linalg.svd(centred.double(), full_matrices=True)
        rot = vh.T.to(points.dtype)
    else:
        rot = torch.eye(3, dtype=points.dtype, device=points.device)
    if torch.linalg.det(rot) < 0:
        rot = rot * torch.tensor([1.0, 1.0, -1.0], dtype=points.dtype, device=points.device)
    local = centred @ rot
    lo = torch.quantile(local, 0.02, dim=0)
    hi = torch.quantile(local, 0.98, dim=0)
    scale = (0.5 * (hi - lo)).clamp_min(0.01)
    exps = torch.full((2,), 0.5, dtype=points.dtype, device=points.device)
    return scale, exps, rot, mean + rot @ (0.5 * (hi + lo))


def _poorly_fitted_cluster(points, distance, threshold, eps, min_points):
    """Largest DBSCAN cluster (indices) of the points farther than ``threshold`` from the fit."""
    from sklearn.cluster import DBSCAN

    bad = torch.nonzero(distance > threshold)[:, 0]
    if len(bad) < min_points:
        return None
    labels = DBSCAN(eps=eps, min_samples=4).fit_predict(points[bad].cpu().numpy())
    if (labels >= 0).sum() == 0:
        return None
    values, counts = torch.unique(torch.as_tensor(labels[labels >= 0]), return_counts=True)
    if counts.max() < min_points:
        return None
    return bad[torch.as_tensor(labels) == values[counts.argmax()]]


def grow(
    points,
    scale,
    exponents,
    rotation,
    translation,
    active,
    valid=None,
    max_primitives=8,
    threshold=0.02,
    min_share=0.01,
    iterations=6,
    rounds=None,
    dtype=torch.float64,
):
    """Add primitives where the fit is poor, one round at a time, refining after each round.

    Every object with fewer than ``max_primitives`` primitives and a cluster of at least
    ``min_share`` of its points farther than ``threshold`` (normalised units) from its primitives
    gets a new primitive on that cluster's principal box; the primitives of the objects not yet
    full are then refined with LM (which re-assigns points, so the new primitive takes over the
    part it was placed on); full objects are left as they are.

    Parameters
    ----------
    points, scale, exponents, rotation, translation, active, valid
        As for :func:`levenberg_marquardt`; free (inactive) slots are used for new primitives and
        the tensors are widened when an object has none left.
    max_primitives : int
    threshold : float
    min_share : float
    iterations : int
        LM iterations after each round.
    rounds : int, optional
        At most this many rounds (default ``max_primitives``).
    dtype : torch.dtype

    Returns
    -------
    dict
        As :func:`levenberg_marquardt`.
    """
    b, n, _ = points.shape
    valid = torch.ones(b, n, dtype=torch.bool, device=points.device) if valid is None else valid
    width = max(active.shape[1], max_primitives)
    pad = width - active.shape[1]
    if pad > 0:
        scale = torch.cat([scale, scale.new_full((b, pad, 3), 0.05)], 1)
        exponents = torch.cat([exponents, exponents.new_ones(b, pad, 2)], 1)
        rotation = torch.cat([rotation, torch.eye(3, dtype=rotation.dtype).expand(b, pad, 3, 3)], 1)
        translation = torch.cat([translation, translation.new_zeros(b, pad, 3)], 1)
        active = torch.cat([active, active.new_zeros(b, pad)], 1)
    params = [scale.clone(), exponents.clone(), rotation.clone(), translation.clone()]
    active = active.clone()
    directions = geometry.fibonacci_directions(128, device=points.device, dtype=points.dtype)
    # Rounds that make an object worse (by the proxy) are not kept for that object.
    best = dict(zip(("scale", "exponents", "rotation", "translation"), (p.clone() for p in params), strict=True))
    best["active"] = active.clone()
    best["chamfer_end"] = chamfer_proxy(points, valid, *params, active, directions)
    # Objects leave the loop once they are full; each round samples and refines only the others
    # (one that found no poorly fitted cluster this round may find one once LM has moved its fit).
    growing = (active.sum(1) < max_primitives) & ~active.all(1)
    for _ in range(max_primitives if rounds is None else rounds):
        index = torch.nonzero(growing)[:, 0]
        if len(index) == 0:
            break
        sub = [t[index] for t in params]
        samples, normals = samples_and_normals(*sub, directions)
        point_to_prim, _ = _primitive_distances(points[index], valid[index], samples, normals)
        distance = point_to_prim.masked_fill(~active[index][:, None, :], float("inf")).min(-1).values
        added = False
        for row, k in enumerate(index.tolist()):
            pts = points[k][valid[k]]
            members = _poorly_fitted_cluster(
                pts, distance[row][valid[k]], threshold, 2.5 * threshold, max(8, int(min_share * len(pts)))
            )
            if members is None:
                continue
            slot = int(torch.nonzero(~active[k])[0, 0])
            for tensor, value in zip(params, box_initialisation(pts[members]), strict=True):
                tensor[k, slot] = value
            active[k, slot] = True
            added = True
        if not added:
            break
        out = levenberg_marquardt(
            points[index],
            *(t[index] for t in params),
            active[index],
            valid=valid[index],
            iterations=iterations,
            dtype=dtype,
        )
        improved = out["chamfer_end"] < best["chamfer_end"][index]
        for key in best:
            mask = improved.reshape(-1, *([1] * (best[key].dim() - 1)))
            best[key][index] = torch.where(mask, out[key].to(best[key].dtype), best[key][index])
        for tensor, key in zip(params, ("scale", "exponents", "rotation", "translation"), strict=True):
            tensor[index] = out[key].to(tensor.dtype)
        active[index] = out["active"]
        growing &= (active.sum(1) < max_primitives) & ~active.all(1)
    return best
