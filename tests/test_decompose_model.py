"""Losses on hand-made cases, network shapes and bounds, shipped weights, degenerate inputs."""

import numpy as np
import pytest
import torch

from sq2img.decompose import DEFAULT_WEIGHTS, decompose_object, decompose_objects, load_model
from sq2img.decompose.fit import geometry
from sq2img.decompose.network import data, losses
from sq2img.decompose.network.model import SuperDec
from sq2img.decompose.network.weights_io import save_weights
from sq2img.errors import Sq2imgError

torch.set_num_threads(1)


def test_chamfer_is_zero_on_samples_and_exact_for_a_shift():
    samples = torch.tensor([[[[0.0, 0, 0], [1.0, 0, 0]]]])  # (B=1, P=1, S=2, 3)
    points = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0]]])
    assign = torch.ones(1, 2, 1)
    exist = torch.ones(1, 1)
    pc, sq, _ = losses.chamfer_terms(points, assign, exist, samples)
    assert pc.item() == pytest.approx(0.0, abs=1e-4) and sq.item() == pytest.approx(0.0, abs=1e-4)
    pc, sq, _ = losses.chamfer_terms(points + torch.tensor([0.0, 0.1, 0.0]), assign, exist, samples)
    assert pc.item() == pytest.approx(0.1, abs=1e-4) and sq.item() == pytest.approx(0.1, abs=1e-4)


def test_chamfer_weights_by_assignment_and_existence():
    samples = torch.tensor([[[[0.0, 0, 0]], [[1.0, 0, 0]]]])  # two primitives, one sample each
    points = torch.tensor([[[0.0, 0, 0]]])
    pc, _, _ = losses.chamfer_terms(points, torch.tensor([[[0.5, 0.5]]]), torch.ones(1, 2), samples)
    assert pc.item() == pytest.approx(0.5, abs=1e-4)  # half the point is charged 1.0
    _, sq, _ = losses.chamfer_terms(points, torch.tensor([[[1.0, 0.0]]]), torch.tensor([[1.0, 0.0]]), samples)
    assert sq.item() == pytest.approx(0.0, abs=1e-4)  # the absent primitive does not count


def test_parsimony_and_existence_values():
    uniform = torch.full((1, 10, 16), 1 / 16)
    one = torch.zeros(1, 10, 16)
    one[..., 0] = 1
    assert losses.parsimony_loss(uniform).item() == pytest.approx(16 / 16**4, rel=1e-4)
    assert losses.parsimony_loss(one).item() == pytest.approx(1 / 16**4, rel=1e-2)
    logits = torch.tensor([[20.0] + [-20.0] * 15])
    assert losses.existence_loss(logits, one).item() == pytest.approx(0.0, abs=1e-6)
    assert losses.existence_loss(-logits, one).item() > 1.0


def test_normal_loss_zero_for_aligned_normals():
    sample_normals = torch.tensor([[[[0.0, 0, 1]]]])
    normals = torch.tensor([[[0.0, 0, -1]]])  # opposite orientation counts as aligned
    value = losses.normal_loss(normals, torch.ones(1, 1, 1), sample_normals, torch.zeros(1, 1, 1, dtype=torch.long))
    assert value.item() == pytest.approx(0.0, abs=1e-6)


def _small_model():
    torch.manual_seed(0)
    return SuperDec({"voxel_channels": (8, 16, 32), "voxel_resolutions": (8, 6, 4), "hidden": 32, "heads": 2})


def test_model_shapes_and_bounds():
    model = _small_model().eval()
    points = torch.rand(2, 300, 3) - 0.5
    with torch.no_grad():
        out = model(points)
    p = model.config["primitives"]
    assert out["scale"].shape == (2, p, 3) and out["exponents"].shape == (2, p, 2)
    assert out["rotation"].shape == (2, p, 3, 3) and out["translation"].shape == (2, p, 3)
    assert out["assign"].shape == (2, 300, p) and out["exist"].shape == (2, p)
    assert ((out["exponents"] >= 0.1) & (out["exponents"] <= 1.9)).all()
    assert (out["scale"] > 0).all()
    torch.testing.assert_close(out["assign"].sum(-1), torch.ones(2, 300))
    eye = torch.eye(3).expand(2, p, 3, 3)
    torch.testing.assert_close(out["rotation"] @ out["rotation"].transpose(-1, -2), eye, atol=1e-5, rtol=0)


def test_training_loss_is_finite_and_backpropagates():
    model = _small_model()
    pts, nrm, _ = data.make_pool(2, 512, seed=1)
    rng = np.random.default_rng(0)
    views = [data.augment(pts[k], nrm[k], 256, rng) for k in range(2)]
    points = torch.as_tensor(np.stack([v[0] for v in views]))
    normals = torch.as_tensor(np.stack([v[1] for v in views]))
    loss, parts = losses.total_loss(model(points), points, geometry.fibonacci_directions(32), normals)
    loss.backward()
    assert torch.isfinite(loss) and set(parts) >= {"pc_sq", "sq_pc", "par", "exist", "normal"}
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_weights_round_trip_with_safetensors(tmp_path):
    model = _small_model()
    path = tmp_path / "w.safetensors"
    save_weights(model, path, {"steps": "3"})
    loaded = load_model(path)
    for key, value in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[key], value)


def test_shipped_weights_are_small_and_load():
    assert DEFAULT_WEIGHTS.is_file() and DEFAULT_WEIGHTS.stat().st_size <= 20 * 1024 * 1024
    model = load_model()
    assert model.config["primitives"] == 16 and model.config["hidden"] == 128 and model.config["layers"] == 3


def test_bad_weights_file_is_a_user_error(tmp_path):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a safetensors file")
    with pytest.raises(Sq2imgError, match="cannot read"):
        load_model(bad)
    with pytest.raises(Sq2imgError, match="not found"):
        load_model(tmp_path / "missing.safetensors")


DEGENERATE = {
    "all_equal": np.tile([[1.0, 2.0, 3.0]], (500, 1)),
    "three_points": np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1.0, 0]]),
    "collinear": np.stack([np.linspace(0, 1, 400), 2 * np.linspace(0, 1, 400), np.zeros(400)], 1),
    "few_duplicated": np.repeat(np.random.default_rng(0).normal(size=(5, 3)), 800, axis=0),
    "huge": np.random.default_rng(1).normal(size=(600, 3)) * 1e7 + 1e9,
    "tiny": np.random.default_rng(2).normal(size=(600, 3)) * 1e-7,
}


@pytest.mark.parametrize("name", sorted(DEGENERATE))
@pytest.mark.parametrize("refine", [True, False])
def test_no_nan_on_degenerate_input(name, refine):
    points = DEGENERATE[name]
    result = decompose_object(points, refine=refine, device="cpu", points_per_object=256, iterations=4)
    assert result.primitives
    values = np.concatenate([np.r_[p.scale, p.exponents, p.rotation, p.translation] for p in result.primitives])
    assert np.isfinite(values).all()
    assert result.assignment.shape == (len(points),)
    assert result.assignment.max() < len(result.primitives)
    # Primitives land where the points are (within the object's extent plus a margin).
    low, high = points.min(0), points.max(0)
    margin = 0.6 * max(np.ptp(points, 0).max(), 1e-9 * max(1.0, np.abs(points).max())) + 1e-6
    for p in result.primitives:
        assert np.all(np.asarray(p.translation) >= low - margin) and np.all(np.asarray(p.translation) <= high + margin)


def test_nan_rows_are_dropped_and_max_primitives_is_respected():
    rng = np.random.default_rng(4)
    points = rng.normal(size=(800, 3))
    points[::50] = np.nan
    result = decompose_object(points, device="cpu", max_primitives=2, points_per_object=256, iterations=3)
    assert 1 <= len(result.primitives) <= 2
    with pytest.raises(Sq2imgError):
        decompose_object(np.full((10, 3), np.nan))
    with pytest.raises(Sq2imgError):
        decompose_object(points, max_primitives=0)


def test_selecting_the_start_before_refining_keeps_the_better_start():
    # Six well separated spheres: a 6-way k-means start fits them (one sphere per cluster), the
    # under-segmenting network's start does not, so choosing before LM must keep the k-means one.
    rng = np.random.default_rng(5)
    centres = np.array([[x, y, 0.0] for x in (-1.0, 0.0, 1.0) for y in (-0.5, 0.5)])
    directions = rng.normal(size=(1200, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    points = 0.2 * directions + np.repeat(centres, 200, axis=0)
    options = dict(device="cpu", init=("network", "kmeans6"), grow_threshold=None, prune_tolerance=None)
    result = decompose_object(points, select="before", points_per_object=512, polish_iterations=0, **options)
    assert len(result.primitives) == 6
    assert result.chamfer < 5e-4  # L2 proxy in the normalised frame (radius 0.5): every sphere fitted
    network_only = dict(options, init=("network",))
    assert decompose_object(points, points_per_object=512, polish_iterations=0, **network_only).chamfer > result.chamfer
    fitted = np.array(sorted(np.round(p.translation, 1).tolist() for p in result.primitives))
    np.testing.assert_allclose(fitted, np.array(sorted(centres.tolist())), atol=0.1)
    with pytest.raises(Sq2imgError, match="select"):
        decompose_object(points, select="sideways", **options)


def test_network_gate_keeps_good_network_fits_and_falls_back_on_poor_ones():
    """The gate with the shipped weights, both branches in one batch: the object whose network + LM
    fit has the lower proxy keeps it, the other gets the full search, exactly as without the gate."""
    rng = np.random.default_rng(6)
    objects = [data.sample_object(data.random_parts(rng, name), 600, rng)[0] for name in ("lamp", "chair")]
    common = dict(device="cpu", points_per_object=256, iterations=3, polish_iterations=3, grow_threshold=None)
    network = decompose_objects(
        objects, init="network", iterations=2, prune_tolerance=None, polish_iterations=0, device="cpu",
        points_per_object=256, grow_threshold=None,
    )  # fmt: skip
    gate = dict(network_fallback_iterations=2, **common)
    kept_all = decompose_objects(objects, network_fallback=1.0, **gate)  # every fit is good enough
    for gated, alone in zip(kept_all, network, strict=True):
        assert gated.fallback is False and gated.chamfer == pytest.approx(alone.chamfer)
        assert len(gated.primitives) == len(alone.primitives)
    proxies = [r.chamfer for r in network]
    assert proxies[0] != proxies[1]
    good, poor = int(np.argmin(proxies)), int(np.argmax(proxies))
    mixed = decompose_objects(objects, network_fallback=float(np.mean(proxies)), **gate)
    assert mixed[good].fallback is False and mixed[good].chamfer == pytest.approx(proxies[good])
    full = decompose_object(objects[poor], **common)  # the default search, no gate
    assert mixed[poor].fallback is True and mixed[poor].chamfer == pytest.approx(full.chamfer)
    assert len(mixed[poor].primitives) == len(full.primitives) and full.fallback is None
    assert [r.fallback for r in decompose_objects(objects, network_fallback=0.0, **gate)] == [True, True]
    for name, value in (("network_fallback", -1.0), ("network_fallback_iterations", -1)):
        with pytest.raises(Sq2imgError, match=name):
            decompose_object(objects[0], **{name: value})


def test_network_views_see_a_turned_object_as_it_stands():
    """A chair lying on its side: among its 24 axis-aligned views is the upright one (the network's
    training pose), so the chosen prediction fits at least as well as the upright chair's; the
    primitives come back in the input's frame."""
    rng = np.random.default_rng(7)
    chair, _ = data.sample_object(data.random_parts(rng, "chair"), 1500, rng)
    turns = geometry.axis_aligned_rotations(24, torch.float64).numpy()
    lying = chair @ turns[4].T
    assert abs(turns[4][2, 2]) < 0.5  # the chair's up axis is not up any more
    network = dict(device="cpu", init="network", refine=False, points_per_object=512)
    upright = decompose_object(chair, network_views=1, **network)
    as_given = decompose_object(lying, network_views=1, **network)
    viewed = decompose_object(lying, network_views=24, **network)
    assert viewed.chamfer <= min(upright.chamfer, as_given.chamfer) * (1 + 1e-4)
    low, high = lying.min(0) - 0.05, lying.max(0) + 0.05
    assert all(np.all((low <= p.translation) & (p.translation <= high)) for p in viewed.primitives)
    six = decompose_object(lying, network_views=6, **network)
    assert six.chamfer <= as_given.chamfer * (1 + 1e-4)
    with pytest.raises(Sq2imgError, match="network_views=5"):
        decompose_object(lying, network_views=5, **network)


@pytest.mark.parametrize("category", data.CATEGORIES)
def test_every_procedural_category_is_a_connected_upright_object(category):
    """Each generator category gives finite parts, sampled into finite points labelled by part, and
    (but for the freely rotated random compositions) stands upright on the floor."""
    rng = np.random.default_rng(11)
    for _ in range(3):
        parts = data.random_parts(rng, category)
        assert 1 <= len(parts) and all(np.isfinite(np.r_[p["scale"], p["translation"]]).all() for p in parts)
        points, part = data.sample_labelled(parts, 800, rng)[0::2]
        assert np.isfinite(points).all() and set(np.unique(part)) <= set(range(len(parts)))
        if category != "random":  # random compositions are rotated freely
            assert points[:, 2].min() > -0.05 and np.ptp(points[:, 2]) > 0.05
    assert set(data.ORGANIC) <= set(data.CATEGORIES) and "random" in data.CATEGORIES
