"""Torch superquadric geometry and the LM refinement on hand-made cases."""

import math

import numpy as np
import pytest
import torch

from sq2img import superquadric
from sq2img.decompose.fit import geometry, metrics, refine, structure
from sq2img.decompose.fit.primitives import PrimitiveBatch
from sq2img.decompose.network import data
from sq2img.rotation import axis_angle_matrix

torch.set_num_threads(1)


def _t(x):
    return torch.as_tensor(np.asarray(x, dtype=np.float64))


@pytest.mark.parametrize("exponents", [(1.0, 1.0), (0.1, 0.1), (0.3, 1.0), (1.9, 0.5)])
def test_radial_distance_matches_numpy_twin(exponents):
    rng = np.random.default_rng(0)
    points = rng.normal(size=(200, 3)) * 0.5
    scale = (0.3, 0.2, 0.1)
    expected = superquadric.radial_distance(points, scale, exponents)
    got = geometry.radial_distance(_t(points), _t(scale), _t(exponents)).numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(
        geometry.inside_outside(_t(points), _t(scale), _t(exponents)).numpy(),
        superquadric.inside_outside(points, scale, exponents),
        rtol=1e-6,
    )


def test_radial_distance_hand_made_values():
    # Unit sphere: radial distance is | |x| - 1 |; a box-like cube (e -> 0.1) at a face centre too.
    sphere = geometry.radial_distance(_t([[2.0, 0, 0], [0, 0, 0.5], [0, 0.3, 0.4]]), _t([1, 1, 1]), _t([1, 1]))
    np.testing.assert_allclose(sphere.numpy(), [1.0, 0.5, 0.5], atol=1e-9)
    cube = geometry.radial_distance(_t([[0, 0, 2.0]]), _t([1, 1, 1]), _t([0.1, 0.1]))
    np.testing.assert_allclose(cube.numpy(), [1.0], atol=1e-6)
    # Far points and the exact centre stay finite with the smallest exponents.
    far = geometry.radial_distance(_t([[1e4, 3e3, 0], [0, 0, 0]]), _t([0.01, 0.01, 0.01]), _t([0.1, 0.1]))
    assert torch.isfinite(far).all()


def test_projected_samples_lie_on_surface_and_have_gradients():
    scale = torch.tensor([[0.3, 0.1, 0.05]], dtype=torch.float64, requires_grad=True)
    exps = torch.tensor([[0.2, 1.5]], dtype=torch.float64, requires_grad=True)
    pts = geometry.project_directions(geometry.fibonacci_directions(64, dtype=torch.float64), scale, exps)
    f = geometry.inside_outside(pts, scale[:, None], exps[:, None])
    np.testing.assert_allclose(f.detach().numpy(), 1.0, rtol=1e-8)
    pts.sum().backward()
    assert torch.isfinite(scale.grad).all() and torch.isfinite(exps.grad).all()


def test_surface_points_match_numpy_twin():
    eta, omega = np.linspace(-1.5, 1.5, 7), np.linspace(-3, 3, 7)
    got = geometry.surface_points(_t(eta), _t(omega), _t([0.3, 0.2, 0.1]), _t([0.5, 1.2])).numpy()
    np.testing.assert_allclose(got, superquadric.surface_points(eta, omega, (0.3, 0.2, 0.1), (0.5, 1.2)), atol=1e-9)


def test_rotation_round_trip_and_6d():
    rot = _t(axis_angle_matrix([1, 2, 3], 70))
    q = geometry.matrix_to_quaternion(rot)
    np.testing.assert_allclose(geometry.quaternion_to_matrix(q).numpy(), rot.numpy(), atol=1e-9)
    d6 = torch.cat([rot[:, 0], rot[:, 1]])
    np.testing.assert_allclose(geometry.rotation_6d_to_matrix(d6).numpy(), rot.numpy(), atol=1e-9)


def test_surface_area_of_sphere():
    area = geometry.surface_area(_t([1.0, 1.0, 1.0]), _t([1.0, 1.0]), resolution=48)
    assert area.item() == pytest.approx(4 * math.pi, rel=0.01)


def _batch(scale, exponents, rotation, translation):
    """Every primitive active, existence 1, no assignment."""
    b, p = scale.shape[:2]
    return PrimitiveBatch(
        scale, exponents, rotation, translation, torch.ones(b, p, dtype=torch.bool), torch.ones(b, p, dtype=scale.dtype)
    )


def test_lm_alone_fits_back_a_known_superquadric():
    rng = np.random.default_rng(3)
    rotation = axis_angle_matrix([0.3, 0.2, 1.0], 35)
    part = data._part((0.3, 0.15, 0.1), (0.4, 0.8), (0.05, -0.02, 0.03), rotation)
    points = torch.as_tensor(data.sample_object([part], 1024, rng)[0])[None]
    start = dict(
        scale=torch.full((1, 1, 3), 0.2),
        exponents=torch.ones(1, 1, 2),
        rotation=torch.as_tensor(axis_angle_matrix([0, 0, 1], 20), dtype=torch.float32)[None, None],
        translation=points.mean(1)[:, None],
    )
    fit = refine.levenberg_marquardt(points, _batch(**start), iterations=30)
    assert fit.chamfer.item() < fit.start_chamfer.item()
    out = fit.primitives
    np.testing.assert_allclose(np.sort(out.scale[0, 0].numpy()), [0.1, 0.15, 0.3], atol=0.012)
    np.testing.assert_allclose(out.translation[0, 0].numpy(), [0.05, -0.02, 0.03], atol=0.01)
    # The fitted surface passes through the points: radial distances are small.
    local = geometry.to_local(points[0].double(), out.rotation[0].double(), out.translation[0].double())
    d = geometry.radial_distance(local, out.scale[0, :, None].double(), out.exponents[0, :, None].double())
    assert d.mean().item() < 0.005


def test_lm_never_worse_and_never_nan_on_a_bad_start():
    points = torch.rand(2, 256, 3) - 0.5
    start = _batch(
        torch.full((2, 3, 3), 1e-3), torch.full((2, 3, 2), 1.9), torch.eye(3).repeat(2, 3, 1, 1), torch.zeros(2, 3, 3)
    )
    fit = refine.levenberg_marquardt(points, start, iterations=4)
    assert torch.isfinite(fit.primitives.scale).all() and torch.isfinite(fit.primitives.translation).all()
    assert (fit.chamfer <= fit.start_chamfer + 1e-9).all()


def _sphere(radius, count=2048):
    directions = geometry.fibonacci_directions(count, dtype=torch.float64)
    return radius * directions


def test_chamfer_proxy_is_the_squared_distance_between_concentric_spheres():
    # Points on a sphere of radius 0.3 + 0.02 along the same directions as the samples of a
    # spherical primitive of radius 0.3: each point's nearest sample is its radial partner (and
    # back), 0.02 away, so the L2 proxy is 0.02 ** 2 (a mean of plain distances would give 0.02).
    points = _sphere(0.32, 512)[None]
    valid = torch.ones(1, points.shape[1], dtype=torch.bool)
    sphere = _batch(
        torch.full((1, 1, 3), 0.3, dtype=torch.float64),
        torch.ones(1, 1, 2, dtype=torch.float64),
        torch.eye(3, dtype=torch.float64)[None, None],
        torch.zeros(1, 1, 3, dtype=torch.float64),
    )
    proxy = metrics.chamfer_proxy(points, sphere, valid, geometry.fibonacci_directions(512, dtype=torch.float64))
    assert proxy.item() == pytest.approx(0.02**2, rel=1e-6)


def test_grow_adds_a_primitive_where_the_fit_misses_and_leaves_full_objects_alone():
    # Two spheres of radius 0.15; object 0 starts with a primitive on one of them only, object 1
    # already has its maximum of one primitive and must come back unchanged.
    cloud = torch.cat(
        [_sphere(0.15, 1024) - torch.tensor([0.25, 0, 0]), _sphere(0.15, 1024) + torch.tensor([0.25, 0, 0])]
    )
    points = cloud[None].repeat(2, 1, 1)
    scale = torch.full((2, 1, 3), 0.15, dtype=torch.float64)
    exponents = torch.ones(2, 1, 2, dtype=torch.float64)
    rotation = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1, 1)
    translation = torch.tensor([-0.25, 0.0, 0.0], dtype=torch.float64).repeat(2, 1, 1)
    start = _batch(scale, exponents, rotation, translation)
    common = dict(threshold=0.02, iterations=6)
    grown = structure.grow(points[:1], start.select([0]), max_primitives=2, **common)
    assert grown.primitives.active[0].sum().item() == 2
    assert grown.chamfer[0].item() < 0.1 * metrics.chamfer_proxy(points[:1], start.select([0])).item()
    centres = grown.primitives.translation[0][grown.primitives.active[0]]
    np.testing.assert_allclose(np.sort(centres[:, 0].numpy()), [-0.25, 0.25], atol=0.02)
    full = structure.grow(points[1:], start.select([1]), max_primitives=1, **common)
    assert full.primitives.active.sum().item() == 1
    assert torch.equal(full.primitives.translation[0, 0], translation[1, 0])


def test_exact_pose_columns_match_finite_differences():
    # Two rotated primitives fitted to a cloud they do not match: every residual group has
    # non-trivial pose derivatives. Compare the Jacobian LM uses with 11 central differences.
    rng = np.random.default_rng(7)
    points = torch.as_tensor(rng.uniform(-0.4, 0.4, size=(1, 300, 3)))
    rotation = torch.stack([torch.as_tensor(axis_angle_matrix(a, d)) for a, d in (([1, 2, 3], 40), ([0, 1, -1], 75))])
    state = refine._State(
        torch.tensor([[[0.2, 0.1, 0.15], [0.1, 0.25, 0.12]]], dtype=torch.float64),
        torch.tensor([[[0.5, 1.2], [1.5, 0.3]]], dtype=torch.float64),
        rotation[None],
        torch.tensor([[[-0.1, 0.05, 0.0], [0.15, -0.1, 0.1]]], dtype=torch.float64),
    )
    active = torch.ones(1, 2, dtype=torch.bool)
    valid = torch.ones(1, 300, dtype=torch.bool)
    directions = geometry.fibonacci_directions(32, dtype=torch.float64)
    samples = geometry.sample_surface(*state.arrays(), directions)
    near_prim, near_dir, nearest = refine._correspondences(samples, points, valid, active)
    label = refine.radial_assignment(points, _batch(*state.arrays()), active)
    weights = (0.5, 1.0, torch.full((1, 2), 0.7, dtype=torch.float64))
    ctx = refine._Context(
        state, points, valid.double(), active, directions, label, near_prim, near_dir, nearest, weights
    )
    base = [r[0] for r in refine._residuals(torch.zeros(1, 1, 1, 11, dtype=torch.float64), ctx)]
    used = refine._jacobian(ctx, base, step=1e-7)
    h = 1e-6
    eye = torch.eye(11, dtype=torch.float64).reshape(11, 1, 1, 11) * h
    plus, minus = refine._residuals(eye, ctx), refine._residuals(-eye, ctx)
    for jac, p, m in zip(used, plus, minus, strict=True):
        reference = torch.movedim((p - m) / (2 * h), 0, -1)
        scale = reference.abs().max()
        assert scale > 0
        np.testing.assert_allclose(jac[..., 5:].numpy(), reference[..., 5:].numpy(), atol=1e-5 * scale.item())
    # Shape-only moves skip the identity pose increments (pose=False) and give the same residuals.
    for fast, full in zip(refine._residuals(eye[:5], ctx, pose=False), refine._residuals(eye[:5], ctx), strict=True):
        torch.testing.assert_close(fast, full, rtol=1e-12, atol=1e-15)


def test_proxy_accuracy_on_a_flat_face_is_the_distance_to_the_face():
    # Points 0.01 above the top face of a thin square slab. The tangent plane of the nearest
    # sample gives their distance, 0.01, once the face carries samples, and far less than the
    # distance to the nearest sample (which grows with the spacing) when it carries few.
    grid = torch.linspace(-0.3, 0.3, 40, dtype=torch.float64)
    xs, ys = torch.meshgrid(grid, grid, indexing="ij")
    points = torch.stack([xs.reshape(-1), ys.reshape(-1), torch.full((1600,), 0.03, dtype=torch.float64)], -1)[None]
    shape = (
        torch.tensor([[[0.4, 0.4, 0.02]]], dtype=torch.float64),
        torch.full((1, 1, 2), 0.1, dtype=torch.float64),
        torch.eye(3, dtype=torch.float64)[None, None],
        torch.zeros(1, 1, 3, dtype=torch.float64),
    )
    valid = torch.ones(1, 1600, dtype=torch.bool)
    results = {}
    for count in (128, 1024):
        samples, normals = metrics.samples_and_normals(
            *shape, geometry.fibonacci_directions(count, dtype=torch.float64)
        )
        to_prim, _ = metrics.primitive_distances(points, valid, samples, normals)
        nearest = torch.cdist(points[0], samples[0, 0]).min(1).values
        results[count] = ((to_prim[0, :, 0] ** 2).mean().item(), (nearest**2).mean().item())
    assert results[1024][0] == pytest.approx(0.01**2, rel=0.05)
    assert results[128][0] < 0.5 * results[128][1]


def test_density_clusters_find_blobs_and_noise():
    rng = np.random.default_rng(0)
    blobs = [rng.normal(size=(150, 3)) * 0.02 + centre for centre in ([-0.3, 0, 0], [0.3, 0, 0])]
    noise = np.array([[0.0, 0.4, 0.4], [0.0, -0.4, -0.4]])
    labels = structure.density_clusters(np.concatenate(blobs + [noise]), eps=0.05)
    assert labels[-2:].tolist() == [-1, -1]
    assert len(set(labels[:150])) == 1 and len(set(labels[150:300])) == 1 and labels[0] != labels[150]


def test_k_d_tree_neighbours_match_the_dense_ones_used_on_a_gpu():
    # The CPU path (scipy k-d trees) and the dense path (distance matrices) give the same answers,
    # with ignored points and samples, and with the non-finite samples of a degenerate primitive.
    rng = torch.Generator().manual_seed(0)
    points = torch.rand(3, 200, 3, generator=rng) - 0.5
    samples = torch.rand(3, 4, 16, 3, generator=rng) - 0.5
    normals = torch.nn.functional.normalize(torch.randn(3, 4, 16, 3, generator=rng), dim=-1)
    valid = torch.rand(3, 200, generator=rng) > 0.2
    ok = torch.rand(3, 64, generator=rng) > 0.3
    flat = samples.reshape(3, 64, 3)
    trees = metrics.mutual_nearest(points, flat, valid, ok)
    dense = metrics._mutual_nearest_dense(points, flat, valid, ok)
    assert torch.equal(trees[0], dense[0]) and torch.equal(trees[2][ok], dense[2][ok])
    torch.testing.assert_close(trees[1], dense[1], atol=1e-5, rtol=0)
    torch.testing.assert_close(trees[3], dense[3], atol=1e-5, rtol=0)
    for got, want in zip(
        metrics.primitive_distances(points, valid, samples, normals),
        metrics._primitive_distances_dense(points, valid, samples, normals),
        strict=True,
    ):
        torch.testing.assert_close(got, want, atol=1e-5, rtol=0)
    broken = samples.clone()
    broken[0, 1] = float("nan")
    to_prim, to_cloud = metrics.primitive_distances(points, valid, broken, normals)
    assert torch.isfinite(to_prim[:, :, 0]).all() and torch.isfinite(to_cloud[:, 0]).all()


def test_lm_stops_early_once_no_object_improves():
    rng = np.random.default_rng(3)
    part = data._part((0.3, 0.15, 0.1), (0.4, 0.8), (0.05, -0.02, 0.03), axis_angle_matrix([0, 0, 1], 10))
    points = torch.as_tensor(data.sample_object([part], 256, rng)[0])[None]
    start = _batch(torch.full((1, 1, 3), 0.2), torch.ones(1, 1, 2), torch.eye(3)[None, None], points.mean(1)[:, None])
    early = refine.levenberg_marquardt(points, start, iterations=16, tolerance=0.2)
    assert early.chamfer.item() < early.start_chamfer.item()
    # It is the fit of a shorter run: LM stopped after fewer than the 16 iterations asked for.
    shorter = (refine.levenberg_marquardt(points, start, iterations=k).primitives.scale for k in range(1, 16))
    assert any(torch.equal(scale, early.primitives.scale) for scale in shorter)


def test_principal_boxes_search_every_cloud_at_once_as_one_by_one():
    from sq2img.decompose.fit import boxfit

    rng = np.random.default_rng(3)
    half = np.array([0.4, 0.2, 0.05])
    turn = axis_angle_matrix([1, 2, 0.5], 35)
    box, _ = boxfit.box_surface_samples(half, 800, rng)
    clouds = np.stack([box @ turn.T, rng.normal(size=(800, 3)) * [0.3, 0.2, 0.1]])
    frames, lo, hi = boxfit.principal_boxes(clouds)
    for k, cloud in enumerate(clouds):
        one = boxfit.principal_box(cloud)
        np.testing.assert_allclose(frames[k], one[0], atol=1e-12)
        np.testing.assert_allclose(np.c_[lo[k], hi[k]], np.c_[one[1], one[2]], atol=1e-12)
    np.testing.assert_allclose(np.abs(frames[0].T @ turn), np.eye(3), atol=0.02)  # the box's own axes
    np.testing.assert_allclose(0.5 * (hi[0] - lo[0]), half, atol=0.01)
    fits = boxfit.one_box_fits(clouds, [0.03, 0.03])  # about the spacing of 800 points on that box
    assert fits[0] is not None and fits[1] is None


def test_axis_aligned_rotations_are_the_cube_group_with_the_identity_first():
    for count in (1, 6, 24):
        turns = geometry.axis_aligned_rotations(count, torch.float64)
        assert turns.shape == (count, 3, 3)
        torch.testing.assert_close(turns[0], torch.eye(3, dtype=torch.float64))
        torch.testing.assert_close(turns @ turns.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(count, 3, 3))
        assert torch.allclose(torch.linalg.det(turns), torch.ones(count, dtype=torch.float64))
        assert len({tuple(t.flatten().tolist()) for t in turns}) == count
    ups = geometry.axis_aligned_rotations(6, torch.float64)[:, 2]  # the axis each one turns onto +z
    assert sorted(map(tuple, ups.abs().tolist())) == sorted(map(tuple, torch.eye(3).repeat(2, 1).tolist()))
    with pytest.raises(ValueError, match="count=5"):
        geometry.axis_aligned_rotations(5)


def test_rotated_primitives_move_with_their_points():
    rng = np.random.default_rng(3)
    batch = PrimitiveBatch(
        torch.tensor(rng.uniform(0.1, 0.3, (2, 3, 3))),
        torch.tensor(rng.uniform(0.3, 1.5, (2, 3, 2))),
        torch.tensor(np.stack([[axis_angle_matrix(rng.normal(size=3), 30.0 * k) for k in range(3)]] * 2)),
        torch.tensor(rng.normal(scale=0.2, size=(2, 3, 3))),
        torch.ones(2, 3, dtype=torch.bool),
        torch.ones(2, 3, dtype=torch.float64),
    )
    turns = geometry.axis_aligned_rotations(24, torch.float64)[[5, 17]]
    directions = geometry.fibonacci_directions(16, dtype=torch.float64)
    before = geometry.sample_surface(*batch.params, directions)
    after = geometry.sample_surface(*batch.rotated(turns).params, directions)
    torch.testing.assert_close(after, torch.einsum("bij,bpkj->bpki", turns, before))
