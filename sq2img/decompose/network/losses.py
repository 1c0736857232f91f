"""Self-supervised losses of SuperDec (Sec. 3.1.1): Chamfer both ways, normals, parsimony, existence.

All distances are Euclidean, in the normalised frame of the input (sphere of radius 0.5).
"""

from collections.abc import Mapping

import torch
from torch.nn import functional as F

from sq2img.decompose.fit import geometry


def _squared_distances(a, b):
    """Pairwise squared distances (B, N, M) between a (B, N, 3) and b (B, M, 3), clamped at 0."""
    d = (a * a).sum(-1)[..., :, None] + (b * b).sum(-1)[..., None, :] - 2.0 * a @ b.transpose(-1, -2)
    return d.clamp_min(0.0)


def chamfer_terms(
    points: torch.Tensor, assign: torch.Tensor, exist: torch.Tensor, samples: torch.Tensor, existence_floor: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The two Chamfer terms of the reconstruction loss.

    Parameters
    ----------
    points : (B, N, 3) torch.Tensor
        Input points.
    assign : (B, N, P) torch.Tensor
        Soft assignment ``m_ij`` (rows sum to 1).
    exist : (B, P) torch.Tensor
        Existence probabilities ``alpha_j``; used as weights only (no gradient flows into them:
        the existence head is taught by :func:`existence_loss`).
    samples : (B, P, S, 3) torch.Tensor
        Surface samples of each primitive (world frame).
    existence_floor : float
        Lower bound of the existence weights in ``sq_to_pc`` (training uses 0.2).

    Returns
    -------
    pc_to_sq : (B,) torch.Tensor
        ``1/N sum_i sum_j m_ij min_s d(x_i, x'_js)``.
    sq_to_pc : (B,) torch.Tensor
        ``sum_j alpha_j sum_s min_i d / (S sum_j alpha_j)``.
    nearest : (B, N, P) torch.LongTensor
        Index ``s`` of the nearest sample of each primitive to each point.
    """
    b, p, s, _ = samples.shape
    d2 = _squared_distances(points, samples.reshape(b, p * s, 3)).reshape(b, -1, p, s)
    point_min, nearest = d2.min(-1)
    pc_to_sq = (assign * torch.sqrt(point_min + 1e-10)).sum(-1).mean(-1)
    sample_min = torch.sqrt(d2.min(1).values + 1e-10).mean(-1)  # (B, P)
    # The floor keeps absent primitives on the surface: with a zero weight they would get no
    # gradient at all, never win points back, and training would collapse to a few primitives.
    weight = exist.detach().clamp_min(existence_floor)
    sq_to_pc = (weight * sample_min).sum(-1) / weight.sum(-1).clamp_min(1e-6)
    return pc_to_sq, sq_to_pc, nearest


def normal_loss(
    normals: torch.Tensor, assign: torch.Tensor, sample_normals: torch.Tensor, nearest: torch.Tensor
) -> torch.Tensor:
    """Assignment-weighted ``1 - |cos|`` between point normals and the nearest sample's normal.

    A simplified form of the normal term of Yang et al. (2021): it only aligns orientations, the
    distance part being covered by the Chamfer terms.

    Parameters
    ----------
    normals : (B, N, 3) torch.Tensor
        Unit normals of the input points.
    assign : (B, N, P) torch.Tensor
    sample_normals : (B, P, S, 3) torch.Tensor
        World-frame unit normals of the surface samples.
    nearest : (B, N, P) torch.LongTensor
        From :func:`chamfer_terms`.

    Returns
    -------
    (B,) torch.Tensor
    """
    b, p, s, _ = sample_normals.shape
    n = normals.shape[1]
    flat = sample_normals.reshape(b, p * s, 3)
    index = (nearest + torch.arange(p, device=nearest.device) * s).reshape(b, n * p)
    picked = torch.gather(flat, 1, index[..., None].expand(-1, -1, 3)).reshape(b, n, p, 3)
    cos = torch.abs((picked * normals[:, :, None, :]).sum(-1))
    return (assign * (1.0 - cos)).sum(-1).mean(-1)


def primitive_mass(assign: torch.Tensor) -> torch.Tensor:
    """``m_j = sum_i m_ij / N``: share of the points claimed by each primitive, (B, N, P) -> (B, P)."""
    return assign.mean(1)


def parsimony_loss(assign: torch.Tensor) -> torch.Tensor:
    """The 0.5-norm parsimony term of the paper, ``((1/P) sum_j sqrt(m_j) / P)^2``.

    ``k`` equally used primitives cost ``k / P^4``; with the paper's weights (0.1, then 0.6) the
    term is a gentle push towards fewer primitives rather than a force that collapses them.

    Parameters
    ----------
    assign : (B, N, P) torch.Tensor

    Returns
    -------
    (B,) torch.Tensor
    """
    m = primitive_mass(assign)
    p = m.shape[-1]
    return (torch.sqrt(m + 1e-8).sum(-1) / p**2) ** 2


def existence_loss(exist_logit: torch.Tensor, assign: torch.Tensor, threshold: float = 0.01) -> torch.Tensor:
    """BCE of the existence head against the segmentation's own verdict ``m_j > threshold``.

    Parameters
    ----------
    exist_logit : (B, P) torch.Tensor
        Pre-sigmoid existence.
    assign : (B, N, P) torch.Tensor
    threshold : float
        Minimum share of points for a primitive to count as present.

    Returns
    -------
    (B,) torch.Tensor
    """
    target = (primitive_mass(assign) > threshold).to(exist_logit.dtype).detach()
    return F.binary_cross_entropy_with_logits(exist_logit, target, reduction="none").mean(-1)


def total_loss(
    prediction: Mapping[str, torch.Tensor],
    points: torch.Tensor,
    directions: torch.Tensor,
    normals: torch.Tensor | None = None,
    parsimony_weight: float = 0.1,
    existence_weight: float = 0.01,
    normal_weight: float = 0.02,
    existence_floor: float = 0.2,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Eq. 3 with the reconstruction terms of Eq. 4, averaged over the batch.

    Parameters
    ----------
    prediction : dict
        Output of :class:`sq2img.decompose.network.model.SuperDec`.
    points : (B, N, 3) torch.Tensor
    directions : (S, 3) torch.Tensor
        Surface sampling directions (:func:`geometry.fibonacci_directions`).
    normals : (B, N, 3) torch.Tensor, optional
        Enables the normal term.
    parsimony_weight, existence_weight, normal_weight : float
    existence_floor : float
        See :func:`chamfer_terms`.

    Returns
    -------
    total : torch.Tensor
        Scalar loss.
    parts : dict of float
        Each term's batch mean, for logging.
    """
    pr = prediction
    samples = geometry.sample_surface(pr["scale"], pr["exponents"], pr["rotation"], pr["translation"], directions)
    pc_sq, sq_pc, nearest = chamfer_terms(points, pr["assign"], pr["exist"], samples, existence_floor)
    par = parsimony_loss(pr["assign"])
    ex = existence_loss(pr["exist_logit"], pr["assign"])
    total = pc_sq + sq_pc + parsimony_weight * par + existence_weight * ex
    parts = {
        "pc_sq": pc_sq.mean().item(),
        "sq_pc": sq_pc.mean().item(),
        "par": par.mean().item(),
        "exist": ex.mean().item(),
    }
    if normals is not None and normal_weight > 0:
        local = geometry.project_directions(directions, pr["scale"], pr["exponents"])
        local_normals = geometry.surface_normals(local, pr["scale"][..., None, :], pr["exponents"][..., None, :])
        world_normals = torch.einsum("bpij,bpsj->bpsi", pr["rotation"], local_normals)
        nor = normal_loss(normals, pr["assign"], world_normals, nearest)
        total = total + normal_weight * nor
        parts["normal"] = nor.mean().item()
    parts["primitives"] = (pr["exist"] > 0.5).float().sum(-1).mean().item()
    return total.mean(), parts


def _shape_matrix(scale, rotation):
    """``R diag(s) R^T`` (..., 3, 3): a primitive's extent, the same for any order or sign of its axes."""
    return torch.einsum("...ij,...j,...kj->...ik", rotation, scale, rotation)


def match_primitives(
    prediction: Mapping[str, torch.Tensor], target: Mapping[str, torch.Tensor]
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Hungarian matching of predicted primitives to each view's target primitives.

    The cost of pairing query ``p`` with target ``t`` is the L1 distance of their centres and of
    their shape matrices (:func:`_shape_matrix`) minus the share of ``t``'s points that ``p``
    claims; :func:`scipy.optimize.linear_sum_assignment` minimises the sum.

    Parameters
    ----------
    prediction : dict
        Output of :class:`sq2img.decompose.network.model.SuperDec` (P queries).
    target : dict
        ``scale``, ``rotation``, ``translation`` (B, T, ...), ``active`` (B, T) and ``labels`` (B, N).

    Returns
    -------
    list of (queries, targets) LongTensor pairs, one per view.
    """
    from scipy.optimize import linear_sum_assignment

    with torch.no_grad():
        centre = torch.cdist(prediction["translation"], target["translation"], p=1)  # (B, P, T)
        shape_p = _shape_matrix(prediction["scale"], prediction["rotation"]).flatten(-2)
        shape_t = _shape_matrix(target["scale"], target["rotation"]).flatten(-2)
        shape = torch.cdist(shape_p, shape_t, p=1)
        members = F.one_hot(target["labels"], target["active"].shape[1]).to(prediction["assign"].dtype)
        claimed = torch.einsum("bnp,bnt->bpt", prediction["assign"], members) / members.sum(1)[:, None].clamp_min(1)
        cost = (centre + shape - claimed).cpu().numpy()
    matches = []
    for b in range(cost.shape[0]):
        real = torch.nonzero(target["active"][b])[:, 0].cpu().numpy()
        rows, cols = linear_sum_assignment(cost[b][:, real])
        matches.append((torch.as_tensor(rows), torch.as_tensor(real[cols])))
    return matches


def supervised_loss(
    prediction: Mapping[str, torch.Tensor], target: Mapping[str, torch.Tensor]
) -> tuple[torch.Tensor, dict[str, float]]:
    """Supervision by the optimiser's fits: matched parameters, the assignment and existence.

    After :func:`match_primitives`, each matched query is pulled to its target's centre and shape
    matrix (L1), and to its exponents (L1, weight 0.1: the exponents belong to the axes, which the
    shape matrix does not order); every point's assignment is taught its target primitive's query
    (cross-entropy); existence is 1 for matched queries, 0 for the others (BCE).

    Returns
    -------
    total : (B,) torch.Tensor
    parts : dict of float
    """
    matches = match_primitives(prediction, target)
    params, assign_ce = [], []
    exist_target = torch.zeros_like(prediction["exist"])
    for k, (queries, targets) in enumerate(matches):
        queries, targets = queries.to(prediction["exist"].device), targets.to(prediction["exist"].device)
        exist_target[k, queries] = 1.0
        centre = (prediction["translation"][k, queries] - target["translation"][k, targets]).abs().sum(-1)
        shape_p = _shape_matrix(prediction["scale"][k, queries], prediction["rotation"][k, queries])
        shape_t = _shape_matrix(target["scale"][k, targets], target["rotation"][k, targets])
        shape = (shape_p - shape_t).abs().sum((-1, -2))
        exps = (prediction["exponents"][k, queries] - target["exponents"][k, targets]).abs().sum(-1)
        params.append((centre + shape + 0.1 * exps).mean())
        query_of = torch.full((target["active"].shape[1],), 0, dtype=torch.long, device=queries.device)
        query_of[targets] = queries
        chosen = prediction["assign"][k].gather(1, query_of[target["labels"][k]][:, None])[:, 0]
        assign_ce.append(-torch.log(chosen.clamp_min(1e-6)).mean())
    param_loss, assign_loss = torch.stack(params), torch.stack(assign_ce)
    exist = F.binary_cross_entropy_with_logits(prediction["exist_logit"], exist_target, reduction="none").mean(-1)
    total = param_loss + assign_loss + exist
    parts = {
        "sup_params": param_loss.mean().item(),
        "sup_assign": assign_loss.mean().item(),
        "sup_exist": exist.mean().item(),
    }
    return total, parts
