"""Batched Levenberg-Marquardt refinement of superquadrics (Sec. 3.1.2).

All primitives of all objects are refined at once. Each primitive has 11 parameters (log scale 3,
exponent logits 2, a rotation increment 3, translation 3) and its residuals depend on its own
parameters only, so the normal equations are block diagonal: one 11x11 system per primitive,
solved in a single batched call. Residual groups:

* the paper's point residuals ``r_i = m_ij d_rad(x_i; theta_j)``, the soft assignment sharpened to
  its argmax and re-estimated from the radial distances every few iterations (EM style);
* the paper's surface residuals: distance of ``K`` surface samples of each primitive to their
  nearest input point; each sample stands for an equal share of its primitive's area and all
  samples of an object weigh as much as its points (the completeness half of the Chamfer
  distance, so a primitive spanning empty space is penalised by its area, not its point count);
* an added point-to-plane term: distance of each point to the tangent plane of its nearest surface
  sample (the accuracy half of the Chamfer distance), which removes the bias of the radial
  distance near the flat faces of elongated primitives.

The Jacobian's 6 pose columns (rotation increment, shift) are exact; its 5 shape columns come from
forward differences with respect to a vector added to every primitive at once, which separates
exactly because no residual sees two primitives; all 5 directions are evaluated in one broadcast
call. Damping is adapted per primitive (accepted steps shrink it,
rejected ones grow it), non-finite candidates are rejected, and each object's final fit is
compared to its start with a Chamfer proxy and reset if it got worse, so the result is never NaN
and never worse than the input.
"""

import torch

from sq2img.decompose.fit import geometry
from sq2img.decompose.fit.metrics import PROXY_SAMPLES, chamfer_proxy, mutual_nearest
from sq2img.decompose.fit.primitives import Fit, PrimitiveBatch

_E_LOW, _E_HIGH = 0.1, 1.9
_S_LOW, _S_HIGH = 2e-3, 1.0


def exponent_logit(exponents: torch.Tensor) -> torch.Tensor:
    """Inverse of the exponent map ``0.1 + 1.8 * sigmoid(u)``; exponents are clipped inside."""
    unit = ((exponents - _E_LOW) / (_E_HIGH - _E_LOW)).clamp(1e-3, 1 - 1e-3)
    return torch.log(unit) - torch.log1p(-unit)


def _exponents(logit):
    return _E_LOW + (_E_HIGH - _E_LOW) * torch.sigmoid(logit)


def _increment_rotation(omega):
    """Rotation of the small increment ``omega`` (..., 3): quaternion (1, omega/2), smooth at 0."""
    q = torch.cat([torch.ones_like(omega[..., :1]), 0.5 * omega], -1)
    return geometry.quaternion_to_matrix(q)


def radial_assignment(
    points: torch.Tensor, primitives: PrimitiveBatch, active: torch.Tensor | None = None
) -> torch.Tensor:
    """Index of the primitive with the smallest radial distance to each point.

    Parameters
    ----------
    points : (B, N, 3) torch.Tensor
    primitives : sq2img.decompose.fit.primitives.PrimitiveBatch
    active : (B, P) bool torch.Tensor, optional
        Primitives allowed to take points (at least one per object; default ``primitives.active``).

    Returns
    -------
    (B, N) torch.LongTensor
    """
    return _radial_labels(points, *primitives.params, primitives.active if active is None else active)


def _radial_labels(points, scale, exponents, rotation, translation, active):
    local = geometry.to_local(points, rotation, translation)  # (B, P, N, 3)
    d = geometry.radial_distance(local, scale[:, :, None], exponents[:, :, None])
    d = torch.nan_to_num(d, nan=float("inf")).masked_fill(~active[:, :, None], float("inf"))
    return d.min(1).indices  # as argmin(1), 60x faster on a CPU (argmin does not vectorise)


class _State:
    """Parameters of every primitive: theta (B, P, 11) relative to a base rotation and centre."""

    def __init__(self, scale: torch.Tensor, exponents: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor):
        self.log_scale = torch.log(scale.clamp(_S_LOW, _S_HIGH))
        self.exp_logit = exponent_logit(exponents)
        self.rotation = rotation
        self.translation = translation

    def theta(self) -> torch.Tensor:
        zeros = torch.zeros_like(self.translation)
        return torch.cat([self.log_scale, self.exp_logit, zeros, zeros], -1)

    def apply(self, delta: torch.Tensor, accept: torch.Tensor) -> None:
        """Move accepted primitives (accept (B, P) bool) by ``delta`` (B, P, 11)."""
        delta = delta * accept[..., None]
        self.log_scale = (self.log_scale + delta[..., 0:3]).clamp(float(torch.log(torch.tensor(_S_LOW))), 0.0)
        self.exp_logit = (self.exp_logit + delta[..., 3:5]).clamp(-7.0, 7.0)
        self.rotation = self.rotation @ _increment_rotation(delta[..., 5:8])
        # Re-orthonormalise so float32 round-off does not accumulate into shear.
        u, _, vh = torch.linalg.svd(self.rotation)
        self.rotation = u @ vh
        self.translation = self.translation + delta[..., 8:11]

    def arrays(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        return torch.exp(self.log_scale), _exponents(self.exp_logit), self.rotation, self.translation


class _Context:
    """Correspondences of one iteration, fixed while its Jacobian and its step are evaluated.

    ``label`` (B, N): primitive of each point for the radial residuals; ``near_prim`` /
    ``near_dir`` (B, N): primitive and sampling direction of each point's nearest surface sample
    (for the point-to-plane residuals); ``nearest`` (B, P, K, 3): nearest input point of every
    surface sample. Points are stored in the base frame of their primitive, so a parameter change
    only needs the small per-primitive increment (rotation, shift) gathered per point.
    """

    def __init__(self, state, points, valid, active, directions, label, near_prim, near_dir, nearest, weights):
        rows = torch.arange(points.shape[0], device=points.device)[:, None]
        self.theta = state.theta()
        self.state, self.rows = state, rows
        self.valid, self.active = valid, active
        self.directions, self.nearest = directions, nearest
        self.label, self.near_prim = label, near_prim
        self.near_dir = directions[near_dir]  # (B, N, 3)
        self.radial_weight, self.plane_weight, self.surface_weight = weights
        self.base_radial = self._base(points, label)
        self.base_plane = self._base(points, near_prim)

    def _base(self, points, label):
        """Points in the base frame of the given primitives, ``R0^T (x - t0)``: (B, N, 3)."""
        r0 = self.state.rotation[self.rows, label]
        return torch.einsum("bnji,bnj->bni", r0, points - self.state.translation[self.rows, label])


def _increments(full, ctx):
    """Per-primitive rotation increments (D, B, P, 3, 3) and shifts in the base frame (D, B, P, 3)."""
    rot = _increment_rotation(full[..., 5:8])
    shift = torch.einsum("bpji,dbpj->dbpi", ctx.state.rotation, full[..., 8:11])
    return rot, shift


def _radial_residuals(shape, rot, shift, ctx):
    """Radial distance of every point to its assigned primitive, (D, B, N) (paper, Sec. 3.1.2).

    ``rot`` and ``shift`` None: the pose at the base (no increment)."""
    local = ctx.base_radial
    if rot is not None:
        local = torch.einsum("dbnji,dbnj->dbni", rot[:, ctx.rows, ctx.label], local - shift[:, ctx.rows, ctx.label])
    scale, exps = (part[:, ctx.rows, ctx.label] for part in shape)
    return geometry.radial_distance(local, scale, exps) * ctx.valid * ctx.radial_weight


def _shape(theta):
    """Semi-axes and exponents of parameters ``theta`` (..., 11).

    Taken per primitive, then gathered per point: the same values as per point, hundreds of
    times fewer exponentials."""
    return torch.exp(theta[..., 0:3]), _exponents(theta[..., 3:5])


def _plane_samples(scale, exps, ctx):
    """Nearest surface sample of every point and its normal in the primitive's frame, (..., N, 3) each.

    ``scale`` and ``exps`` are those of each point's nearest primitive, (..., N, 3) and (..., N, 2)."""
    v = ctx.near_dir * scale
    log_f = geometry.log_inside_outside(v, scale, exps)
    local = v * torch.exp(-0.5 * exps[..., 0:1] * log_f[..., None])
    return local, geometry.surface_normals(local, scale, exps)


def _plane_residuals(shape, rot, shift, ctx):
    """Signed distance of every point to the tangent plane of its nearest surface sample, (D, B, N).

    The radial distance overestimates the true distance near flat faces of elongated primitives;
    this point-to-plane term is the linearised accuracy half of the Chamfer distance and corrects
    that bias. It is evaluated in the primitive's base frame (distances are frame invariant).
    """
    sample, normal = _plane_samples(*(part[:, ctx.rows, ctx.near_prim] for part in shape), ctx)
    if rot is not None:
        r = rot[:, ctx.rows, ctx.near_prim]
        sample = torch.einsum("dbnij,dbnj->dbni", r, sample) + shift[:, ctx.rows, ctx.near_prim]
        normal = torch.einsum("dbnij,dbnj->dbni", r, normal)
    return ((ctx.base_plane - sample) * normal).sum(-1) * ctx.valid * ctx.plane_weight


def _surface_residuals(full, shape, rot, ctx):
    """Distance of each surface sample to its nearest input point, (D, B, P, K) (paper)."""
    local = geometry.project_directions(ctx.directions, *shape)
    if rot is None:
        samples = geometry.to_world(local, ctx.state.rotation, ctx.state.translation)
    else:
        samples = geometry.to_world(local, ctx.state.rotation @ rot, ctx.state.translation + full[..., 8:11])
    res = torch.sqrt(((samples - ctx.nearest) ** 2).sum(-1) + 1e-18)
    return res * (ctx.surface_weight * ctx.active)[..., None]


def _residuals(delta, ctx, pose=True):
    """Residual groups at ``theta + delta``: radial (D,B,N), plane (D,B,N), surface (D,B,P,K).

    ``delta`` is (D, B, P, 11), or (D, 1, 1, 11) to move every primitive the same way (the finite
    difference Jacobian evaluates all 5 shape directions in one broadcast call). ``pose=False``
    when ``delta`` moves no pose parameter (the base residuals, the shape columns): the identity
    increments are skipped, which leaves the values unchanged and saves a third of the work.
    """
    full = ctx.theta + delta
    full = full.expand(full.shape[0], *ctx.theta.shape)
    rot, shift = _increments(full, ctx) if pose else (None, None)
    shape = _shape(full)
    return (
        _radial_residuals(shape, rot, shift, ctx),
        _plane_residuals(shape, rot, shift, ctx),
        _surface_residuals(full, shape, rot, ctx),
    )


def _normal_equations(residuals, jacobians, labels, p):
    """Per-primitive cost (B, P), J^T J (B, P, 11, 11) and J^T r (B, P, 11).

    Point residual groups are scattered to the primitive in ``labels``; the last group (surface
    residuals) is already laid out per primitive.
    """
    *point_groups, surf = residuals
    *point_jacs, surf_jac = jacobians
    b, n = labels[0].shape
    dtype, device = surf.dtype, surf.device
    cost = (surf**2).sum(-1)
    jtj = torch.einsum("bpki,bpkj->bpij", surf_jac, surf_jac)
    jtr = torch.einsum("bpki,bpk->bpi", surf_jac, surf)
    for res, jac, label in zip(point_groups, point_jacs, labels, strict=True):
        cost = cost + torch.zeros(b, p, dtype=dtype, device=device).scatter_add_(1, label, res**2)
        outer = (jac[..., :, None] * jac[..., None, :]).reshape(b, n, 121)
        jtj = jtj + torch.zeros(b, p, 121, dtype=dtype, device=device).scatter_add_(
            1, label[..., None].expand(-1, -1, 121), outer
        ).reshape(b, p, 11, 11)
        jtr = jtr + torch.zeros(b, p, 11, dtype=dtype, device=device).scatter_add_(
            1, label[..., None].expand(-1, -1, 11), jac * res[..., None]
        )
    return cost, jtj, jtr


def _group_costs(residuals, labels, p):
    *point_groups, surf = (torch.nan_to_num(r, nan=1e6, posinf=1e6, neginf=1e6) for r in residuals)
    cost = (surf**2).sum(-1)
    for res, label in zip(point_groups, labels, strict=True):
        cost = cost + torch.zeros_like(cost).scatter_add_(1, label, res**2)
    return cost


def _jacobian(ctx, base, step=1e-6):
    """Jacobians of every residual group, last axis the 11 parameters.

    The 5 shape columns (log scale, exponent logits) are forward differences: each residual
    depends on one primitive only, so moving all primitives by ``step * e_k`` at once gives every
    primitive's column ``k``. The 6 pose columns are exact (:func:`_pose_columns`).
    """
    dtype, device = base[0].dtype, base[0].device
    delta = (torch.eye(11, dtype=dtype, device=device)[:5] * step).reshape(5, 1, 1, 11)
    moved = _residuals(delta, ctx, pose=False)
    shape = [torch.movedim((m - r) / step, 0, -1) for m, r in zip(moved, base, strict=True)]
    return [torch.cat([s, p], -1) for s, p in zip(shape, _pose_columns(ctx), strict=True)]


def _pose_columns(ctx):
    """Derivatives of every residual group by the rotation increment and the shift, (..., 6).

    At ``delta = 0`` the increment rotation is ``I + [omega]x`` to first order, so for a point
    ``x`` in a primitive's base frame (base rotation ``R0``) and a residual with gradient ``g`` in
    that frame: radial ``d/domega = g x x``, ``d/dt = -R0 g``; point-to-plane (sample normal ``n``)
    ``n x x`` and ``-R0 n``; surface sample ``s`` (unit direction ``u`` to its nearest point, in
    world) ``s x R0^T u`` and ``u``. Exact, and 6 fewer residual evaluations than differences.
    """
    rows, rotation = ctx.rows, ctx.state.rotation
    scale, exps = _shape(ctx.theta)
    with torch.enable_grad():
        x = ctx.base_radial.detach().requires_grad_(True)
        d = geometry.radial_distance(x, scale[rows, ctx.label], exps[rows, ctx.label])
        (g,) = torch.autograd.grad(d.sum(), x)
    g = torch.nan_to_num(g, nan=0.0, posinf=0.0, neginf=0.0)
    r0 = rotation[rows, ctx.label]
    radial = torch.cat([torch.cross(g, ctx.base_radial, dim=-1), -torch.einsum("bnij,bnj->bni", r0, g)], -1)
    _, normal = _plane_samples(scale[rows, ctx.near_prim], exps[rows, ctx.near_prim], ctx)
    r0 = rotation[rows, ctx.near_prim]
    plane = torch.cat([torch.cross(normal, ctx.base_plane, dim=-1), -torch.einsum("bnij,bnj->bni", r0, normal)], -1)
    local = geometry.project_directions(ctx.directions, scale, exps)
    diff = geometry.to_world(local, rotation, ctx.state.translation) - ctx.nearest
    u = diff / torch.sqrt((diff * diff).sum(-1, keepdim=True) + 1e-18)
    surface = torch.cat([torch.cross(local, torch.einsum("bpji,bpkj->bpki", rotation, u), dim=-1), u], -1)
    return (
        radial * (ctx.valid * ctx.radial_weight)[..., None],
        plane * (ctx.valid * ctx.plane_weight)[..., None],
        surface * (ctx.surface_weight * ctx.active)[..., None, None],
    )


def _correspondences(samples, points, valid, active):
    """Nearest active sample of each point (primitive, direction) and nearest point of each sample.

    Returns
    -------
    near_prim, near_dir : (B, N) torch.LongTensor
    nearest : (B, P, K, 3) torch.Tensor
        Nearest valid input point of every sample.
    """
    b, p, k, _ = samples.shape
    ok = active[:, :, None].expand(-1, -1, k).reshape(b, p * k)
    to_sample, _, to_point, _ = mutual_nearest(points, samples.reshape(b, p * k, 3), valid, ok)
    nearest = torch.gather(points, 1, to_point[..., None].expand(-1, -1, 3)).reshape(b, p, k, 3)
    return to_sample // k, to_sample % k, nearest


def levenberg_marquardt(
    points: torch.Tensor,
    primitives: PrimitiveBatch,
    valid: torch.Tensor | None = None,
    iterations: int = 12,
    reassign_every: int = 3,
    surface_samples: int = 64,
    damping: float = 1e-2,
    radial_weight: float = 0.5,
    plane_weight: float = 1.0,
    surface_weight: float = 1.0,
    dtype: torch.dtype = torch.float64,
    tolerance: float = 0.0,
) -> Fit:
    """Refine superquadrics of a batch of objects with LM (see the module docstring).

    Parameters
    ----------
    points : (B, N, 3) torch.Tensor
        Normalised input points (padding allowed, see ``valid``).
    primitives : sq2img.decompose.fit.primitives.PrimitiveBatch
        The start; only its active primitives are refined, the others are left untouched and take
        no points. Its ``assignment`` (e.g. the network's), when given, is the initial
        point-to-primitive assignment; else the radial-distance one. Exponents are kept in
        [0.1, 1.9].
    valid : (B, N) bool torch.Tensor, optional
        False for padding points.
    iterations : int
        LM iterations (each one Jacobian and one batched solve).
    reassign_every : int
        Re-estimate the point-to-primitive assignment every this many iterations (0: never).
    surface_samples : int
        Surface residuals per primitive.
    damping : float
        Initial LM damping (relative to the diagonal of J^T J).
    radial_weight, plane_weight, surface_weight : float
        Weights of the radial, point-to-plane and surface-sample residual groups.
    dtype : torch.dtype
        Working precision. float64 (default) gives accurate finite differences; float32 is about
        twice as fast and is used by the pipeline.
    tolerance : float
        Stop early once two iterations in a row lowered no object's cost by more than this
        fraction (0: always run ``iterations``).

    Returns
    -------
    sq2img.decompose.fit.primitives.Fit
        The refined primitives (same shapes; primitives left without points are deactivated; no
        assignment), their proxy ``chamfer`` and the start's ``start_chamfer`` (B,), and the final
        point-to-primitive ``label`` (B, N).
    """
    b, n, _ = points.shape
    p = primitives.width
    out_dtype, device = points.dtype, points.device
    step = 1e-6 if dtype == torch.float64 else 3e-3  # forward-difference step for the precision
    points = points.to(dtype)
    start = primitives.to(dtype=dtype)
    valid = torch.ones(b, n, dtype=torch.bool, device=device) if valid is None else valid
    active = start.active.clone()
    active[active.sum(-1) == 0, 0] = True
    directions = geometry.fibonacci_directions(surface_samples, device=device, dtype=dtype)
    proxy_directions = geometry.fibonacci_directions(PROXY_SAMPLES, device=device, dtype=dtype)
    start_cost = chamfer_proxy(points, start, valid, proxy_directions, active)
    state = _State(*start.params)
    if start.assignment is not None:
        label = start.assignment.masked_fill(~active[:, None, :], -1.0).argmax(-1)
    else:
        label = _radial_labels(points, *state.arrays(), active)
    lam = torch.full((b, p), damping, dtype=dtype, device=device)
    validf = valid.to(dtype)
    eye = torch.eye(11, dtype=torch.float64, device=device)
    stalled = 0
    for it in range(iterations):
        if it > 0 and reassign_every and it % reassign_every == 0:
            label = _radial_labels(points, *state.arrays(), active)
        with torch.no_grad():
            samples = geometry.sample_surface(*state.arrays(), directions)
            near_prim, near_dir, nearest = _correspondences(samples, points, valid, active)
            # Each sample stands for an equal share of its primitive's area, and all samples of an
            # object weigh as much as its points: the completeness half of the Chamfer distance.
            area = geometry.surface_area(*state.arrays()[:2]) * active
            share = area / area.sum(-1, keepdim=True).clamp_min(1e-12)
            sample_weight = torch.sqrt(share * validf.sum(-1, keepdim=True) / surface_samples)
        weights = (radial_weight, plane_weight, surface_weight * sample_weight)
        ctx = _Context(state, points, validf, active, directions, label, near_prim, near_dir, nearest, weights)
        labels = (label, near_prim)
        base = [r[0] for r in _residuals(torch.zeros(1, 1, 1, 11, dtype=dtype, device=device), ctx, pose=False)]
        cost, jtj, jtr = _normal_equations(base, _jacobian(ctx, base, step), labels, p)
        jtj, jtr = jtj.double(), jtr.double()  # the 11x11 solves are cheap in float64
        diag = torch.diagonal(jtj, dim1=-2, dim2=-1)
        system = jtj + lam.double()[..., None, None] * torch.diag_embed(diag + 1e-9) + 1e-10 * eye
        delta = -torch.linalg.solve(system, jtr[..., None])[..., 0]
        delta = torch.nan_to_num(delta, nan=0.0, posinf=0.0, neginf=0.0).to(dtype)
        delta[..., 5:8] = delta[..., 5:8].clamp(-0.5, 0.5)  # keep the rotation increment small
        delta[..., 8:11] = delta[..., 8:11].clamp(-0.2, 0.2)
        new_cost = _group_costs([r[0] for r in _residuals(delta[None], ctx)], labels, p)
        accept = (new_cost < cost) & active & torch.isfinite(new_cost)
        state.apply(delta, accept)
        lam = torch.where(accept, lam * 0.3, lam * 8.0).clamp(1e-7, 1e7)
        if tolerance > 0:
            before = (cost * active).sum(-1)
            gain = (before - (torch.where(accept, new_cost, cost) * active).sum(-1)) / before.clamp_min(1e-12)
            stalled = stalled + 1 if bool((gain <= tolerance).all()) else 0
            if stalled == 2:
                break
    label = _radial_labels(points, *state.arrays(), active)
    counts = torch.zeros(b, p, dtype=dtype, device=device).scatter_add_(1, label, validf)
    keep = active & (counts > 0)
    keep[keep.sum(-1) == 0] = active[keep.sum(-1) == 0]
    result = start.with_params(*state.arrays(), active=keep).replace(assignment=None)
    end_cost = chamfer_proxy(points, result, valid, proxy_directions)
    worse = ~(end_cost <= start_cost)
    # Objects that got worse keep their start (with every primitive LM was given).
    reset = start.replace(active=active, assignment=None)
    refined = result.where(worse, reset).to(dtype=out_dtype)
    return Fit(
        refined,
        torch.where(worse, start_cost, end_cost).to(out_dtype),
        start_cost.to(out_dtype),
        label,
    )
