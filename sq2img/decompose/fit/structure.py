"""Changing how many primitives a fit has: growing them where the fit is poor, pruning unneeded ones.

Both alternate structural changes with short batched Levenberg-Marquardt runs
(:func:`sq2img.decompose.fit.refine.levenberg_marquardt`) and judge every change with the L2 Chamfer
proxy of :mod:`sq2img.decompose.fit.metrics`, so a round that makes an object worse is not kept.
"""

import numpy as np
import torch

from sq2img.decompose.fit import geometry
from sq2img.decompose.fit.metrics import (
    chamfer_proxy,
    fit_distances,
    primitive_distances,
    proxy_from_distances,
    samples_and_normals,
)
from sq2img.decompose.fit.primitives import Fit, PrimitiveBatch
from sq2img.decompose.fit.refine import levenberg_marquardt


def removal_costs(
    points: torch.Tensor, primitives: PrimitiveBatch, valid: torch.Tensor, directions: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Chamfer proxy of every object without each one of its primitives.

    Returns
    -------
    current : (B,) torch.Tensor
        Proxy with all active primitives.
    without : (B, P) torch.Tensor
        Proxy after removing primitive ``j``; ``inf`` for inactive primitives and for the last
        primitive of an object.
    """
    distances = fit_distances(points, primitives, valid, directions)
    active = primitives.active
    current = proxy_from_distances(*distances, valid, active)
    without = []
    for j in range(primitives.width):
        trial = active.clone()
        trial[:, j] = False
        cost = proxy_from_distances(*distances, valid, trial)
        without.append(torch.where(active[:, j] & (trial.sum(1) > 0), cost, torch.full_like(cost, float("inf"))))
    return current, torch.stack(without, 1)


def prune(
    points: torch.Tensor,
    primitives: PrimitiveBatch,
    valid: torch.Tensor | None = None,
    max_primitives: int | None = None,
    tolerance: float = 0.02,
    iterations: int = 4,
    dtype: torch.dtype = torch.float64,
    lm_tolerance: float = 0.0,
    independent: bool = False,
) -> Fit:
    """Greedily remove primitives that the fit does not need, re-refining after each removal.

    At each round every object drops the primitive whose removal raises its Chamfer proxy least,
    if the rise is below ``tolerance`` (relative) or the object still has more than
    ``max_primitives``; a few LM iterations then let the remaining primitives take over.

    Parameters
    ----------
    points, primitives, valid
        As for :func:`levenberg_marquardt`.
    max_primitives : int, optional
        Hard cap per object.
    tolerance : float
        Accepted relative increase of the proxy for one removal.
    iterations : int
        LM iterations after each removal round.
    dtype : torch.dtype
        LM precision.
    lm_tolerance : float
        LM's early-stopping ``tolerance``.
    independent : bool
        Refine after a round only the objects that lost a primitive in it, and stop pruning an
        object at its first round without a removal (as it would alone), so that an object's
        result does not depend on the others of the batch; without it every object is refined
        after every round.

    Returns
    -------
    sq2img.decompose.fit.primitives.Fit
    """
    b, n, _ = points.shape
    valid = torch.ones(b, n, dtype=torch.bool, device=points.device) if valid is None else valid
    directions = geometry.fibonacci_directions(128, device=points.device, dtype=points.dtype)
    fit = None
    pruning = torch.ones(b, dtype=torch.bool, device=points.device)
    for _ in range(primitives.width):
        current, without = removal_costs(points, primitives, valid, directions)
        chamfer = current if fit is None else fit.chamfer
        best, index = without.min(1)
        cap = max_primitives if max_primitives is not None else primitives.width
        remove = torch.isfinite(best) & ((best <= current * (1 + tolerance)) | (primitives.counts > cap)) & pruning
        if not remove.any():
            break
        active = primitives.active.clone()
        active[remove, index[remove]] = False
        rows = torch.nonzero(remove)[:, 0] if independent else torch.arange(b, device=points.device)
        start = primitives.replace(active=active)
        refined = levenberg_marquardt(
            points[rows] if independent else points,
            start.select(rows) if independent else start,
            valid=valid[rows] if independent else valid,
            iterations=iterations,
            dtype=dtype,
            tolerance=lm_tolerance,
        )
        if independent:  # the others keep their fit, and stop
            primitives = _scatter_rows(primitives, rows, refined.primitives).replace(assignment=None)
            fit = Fit(primitives, _scatter(chamfer, rows, refined.chamfer))
            pruning &= remove
        else:
            fit, primitives = refined, refined.primitives
    return fit if fit is not None else Fit(primitives, current)


def box_initialisation(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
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


def density_clusters(points: np.ndarray, eps: float, min_samples: int = 4) -> np.ndarray:
    """DBSCAN labels of ``points`` (M, 3) ndarray: -1 for noise, else a cluster id.

    Core points have at least ``min_samples`` points (themselves included) within ``eps``;
    clusters are the connected components of the core points, and every other point within
    ``eps`` of a core point joins one of its clusters (as in scikit-learn's DBSCAN, up to which
    cluster a border point between two joins). A k-d tree and a sparse graph's components replace
    scikit-learn's estimator, whose per-call overhead dominated growing.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    m = len(points)
    pairs = cKDTree(points).query_pairs(eps, output_type="ndarray")
    degree = np.bincount(pairs.ravel(), minlength=m) + 1
    core = degree >= min_samples
    labels = np.full(m, -1)
    if not core.any():
        return labels
    both = pairs[core[pairs[:, 0]] & core[pairs[:, 1]]]
    graph = coo_matrix((np.ones(len(both)), (both[:, 0], both[:, 1])), shape=(m, m))
    _, components = connected_components(graph, directed=False)
    labels[core] = components[core]
    for a, b in ((0, 1), (1, 0)):  # border points take a neighbouring core point's cluster
        join = core[pairs[:, a]] & ~core[pairs[:, b]]
        labels[pairs[join, b]] = components[pairs[join, a]]
    # Renumber 0..C-1.
    _, labels[labels >= 0] = np.unique(labels[labels >= 0], return_inverse=True)
    return labels


def _poorly_fitted_cluster(points, distance, threshold, eps, min_points):
    """Largest density cluster (indices) of the points farther than ``threshold`` from the fit."""
    bad = torch.nonzero(distance > threshold)[:, 0]
    if len(bad) < min_points:
        return None
    labels = density_clusters(points[bad].cpu().numpy().astype(np.float64), eps)
    if (labels >= 0).sum() == 0:
        return None
    values, counts = np.unique(labels[labels >= 0], return_counts=True)
    if counts.max() < min_points:
        return None
    return bad[torch.as_tensor(labels == values[counts.argmax()], device=bad.device)]


def grow(
    points: torch.Tensor,
    primitives: PrimitiveBatch,
    valid: torch.Tensor | None = None,
    max_primitives: int = 8,
    threshold: float = 0.02,
    min_share: float = 0.01,
    iterations: int = 6,
    rounds: int | None = None,
    dtype: torch.dtype = torch.float64,
    lm_tolerance: float = 0.0,
    independent: bool = False,
) -> Fit:
    """Add primitives where the fit is poor, one round at a time, refining after each round.

    Every object with fewer than ``max_primitives`` primitives and a cluster of at least
    ``min_share`` of its points farther than ``threshold`` (normalised units) from its primitives
    gets a new primitive on that cluster's principal box; the primitives of the objects not yet
    full are then refined with LM (which re-assigns points, so the new primitive takes over the
    part it was placed on); full objects are left as they are.

    Parameters
    ----------
    points, primitives, valid
        As for :func:`levenberg_marquardt`; free (inactive) slots are used for new primitives and
        the batch is widened when an object has none left (new primitives get existence 1).
    max_primitives : int
    threshold : float
    min_share : float
    iterations : int
        LM iterations after each round.
    rounds : int, optional
        At most this many rounds (default ``max_primitives``).
    dtype : torch.dtype
    lm_tolerance : float
        LM's early-stopping ``tolerance``.
    independent : bool
        Refine after a round only the objects that got a primitive in it, and stop growing an
        object at its first round without one (as it would alone), so that an object's result does
        not depend on the others of the batch; without it every object still growing is refined.

    Returns
    -------
    sq2img.decompose.fit.primitives.Fit
    """
    b, n, _ = points.shape
    valid = torch.ones(b, n, dtype=torch.bool, device=points.device) if valid is None else valid
    primitives = primitives.pad(max(primitives.width, max_primitives), existence=1.0).replace(assignment=None)
    params = [t.clone() for t in primitives.params]
    active = primitives.active.clone()
    directions = geometry.fibonacci_directions(128, device=points.device, dtype=points.dtype)
    # Rounds that make an object worse (by the proxy) are not kept for that object.
    best = primitives
    best_chamfer = chamfer_proxy(points, primitives, valid, directions)
    # Objects leave the loop once they are full; each round samples and refines only the others
    # (one that found no poorly fitted cluster this round may find one once LM has moved its fit).
    growing = (active.sum(1) < max_primitives) & ~active.all(1)
    for _ in range(max_primitives if rounds is None else rounds):
        index = torch.nonzero(growing)[:, 0]
        if len(index) == 0:
            break
        sub = [t[index] for t in params]
        samples, normals = samples_and_normals(sub[0], sub[1], sub[2], sub[3], directions)
        point_to_prim, _ = primitive_distances(points[index], valid[index], samples, normals)
        distance = point_to_prim.masked_fill(~active[index][:, None, :], float("inf")).amin(-1)
        added = torch.zeros(b, dtype=torch.bool, device=points.device)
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
            added[k] = True
        if not added.any():
            break
        if independent:
            growing &= added
            index = torch.nonzero(added)[:, 0]
        current = primitives.with_params(*params, active=active)
        fit = levenberg_marquardt(
            points[index],
            current.select(index),
            valid=valid[index],
            iterations=iterations,
            dtype=dtype,
            tolerance=lm_tolerance,
        )
        improved = torch.zeros(b, dtype=torch.bool, device=points.device)
        improved[index] = fit.chamfer < best_chamfer[index]
        refined = _scatter_rows(current, index, fit.primitives)
        best = best.where(improved, refined)
        best_chamfer = torch.where(improved, _scatter(best_chamfer, index, fit.chamfer), best_chamfer)
        params = [t.clone() for t in refined.params]
        active = refined.active.clone()
        growing &= (active.sum(1) < max_primitives) & ~active.all(1)
    return Fit(best, best_chamfer)


def _scatter(values, index, rows):
    out = values.clone()
    out[index] = rows.to(values.dtype)
    return out


def _scatter_rows(batch, index, rows):
    """``batch`` with its objects ``index`` replaced by those of ``rows`` (same width)."""
    changes = {}
    for name in ("scale", "exponents", "rotation", "translation", "active", "existence"):
        changes[name] = _scatter(getattr(batch, name), index, getattr(rows, name))
    return batch.replace(**changes)
