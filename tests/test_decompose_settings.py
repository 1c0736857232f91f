"""The typed primitive batch and the validated decomposition settings."""

import pytest
import torch

from sq2img.decompose.fit.primitives import PrimitiveBatch
from sq2img.decompose.settings import PRESETS, DecomposeSettings
from sq2img.errors import Sq2imgError


def _batch(active):
    active = torch.as_tensor(active)
    b, p = active.shape
    index = torch.arange(b * p, dtype=torch.float32).reshape(b, p)
    return PrimitiveBatch(
        index[..., None].expand(b, p, 3).clone(),
        torch.ones(b, p, 2),
        torch.eye(3).expand(b, p, 3, 3).clone(),
        index[..., None].expand(b, p, 3).clone(),
        active,
        torch.full((b, p), 0.9),
        torch.rand(b, 5, p),
    )


def test_compact_moves_active_primitives_first_and_drops_unused_columns():
    batch = _batch([[False, True, False, True], [True, False, False, False]])
    compact = batch.compact()
    assert compact.width == 2
    assert compact.active.tolist() == [[True, True], [True, False]]
    assert compact.scale[0, :, 0].tolist() == [1.0, 3.0]
    assert compact.scale[1, 0, 0].item() == 4.0
    assert torch.equal(compact.assignment[0], batch.assignment[0][:, [1, 3]])


def test_pad_cat_select_and_to_keep_fields_consistent():
    wide = _batch([[True, True, True]])
    narrow = _batch([[True]])
    both = PrimitiveBatch.cat([narrow, wide])
    assert both.size == 2 and both.width == 3
    assert both.active.tolist() == [[True, False, False], [True, True, True]]
    assert both.existence[0].tolist() == pytest.approx([0.9, 0.0, 0.0])
    assert both.assignment.shape == (2, 5, 3) and both.assignment[0, :, 1:].abs().sum() == 0
    assert torch.equal(both.select([1]).scale, wide.scale)
    doubled = both.to(dtype=torch.float64)
    assert doubled.scale.dtype == torch.float64 and doubled.active.dtype == torch.bool


def test_settings_are_validated_once_and_errors_name_the_field():
    assert DecomposeSettings().init == ("network", "kmeans8") and DecomposeSettings().network_views == 6
    assert DecomposeSettings(init="kmeans5").init == ("kmeans5",)
    for changes, field in (
        ({"max_primitives": 0}, "max_primitives=0"),
        ({"init": ("network", "spectral")}, "init='spectral'"),
        ({"select": "sideways"}, "select='sideways'"),
        ({"iterations": -1}, "iterations=-1"),
        ({"grow_threshold": -0.1}, "grow_threshold=-0.1"),
        ({"kmeans_frame": "world"}, "kmeans_frame='world'"),
        ({"lm_tolerance": 1.5}, "lm_tolerance=1.5"),
        ({"kmeans_restarts": 0}, "kmeans_restarts=0"),
        ({"network_views": 4}, "network_views=4"),
    ):
        with pytest.raises(Sq2imgError, match=field):
            DecomposeSettings(**changes)
    with pytest.raises(Sq2imgError, match="unknown setting 'iteration'"):
        PRESETS["default"].replace(iteration=3)
    large = DecomposeSettings.preset("large-scene", max_primitives=4)
    assert large.init == ("kmeans12",) and large.max_primitives == 4 and large.grow_threshold is None


def test_batched_kmeans_starts_find_separated_clusters_and_cap_k_by_distinct_points():
    from sq2img.decompose.fit.kmeans import kmeans_starts

    generator = torch.Generator().manual_seed(0)
    centres = torch.tensor([[-0.3, 0.0, 0.0], [0.3, 0.0, 0.0], [0.0, 0.3, 0.0]])
    blobs = (centres[:, None, :] + 0.03 * torch.randn(3, 100, 3, generator=generator)).reshape(1, 300, 3)
    same = torch.full((1, 300, 3), 0.1)
    three, eight = kmeans_starts(torch.cat([blobs, same]), [3, 8])
    assert three.active[0].all() and three.active[1].sum() == 1  # identical points: one cluster
    found = three.translation[0][torch.argsort(three.translation[0, :, 0] + 2 * three.translation[0, :, 1])]
    torch.testing.assert_close(found, centres[[0, 1, 2]], atol=0.02, rtol=0)
    assert torch.isfinite(eight.scale).all() and eight.assignment.shape == (2, 300, 8)
    assert (eight.assignment.sum(-1) == 1).all()
    (once,) = kmeans_starts(blobs, [3], restarts=1)  # one seeding finds well separated blobs too
    found = once.translation[0][torch.argsort(once.translation[0, :, 0] + 2 * once.translation[0, :, 1])]
    torch.testing.assert_close(found, centres[[0, 1, 2]], atol=0.02, rtol=0)


def test_kmeans_starts_on_the_objects_axes_are_boxes_in_that_frame():
    """kmeans_frame="object": every cluster's box on the given axes, with the given exponent."""
    from sq2img.decompose.fit.kmeans import kmeans_starts

    generator = torch.Generator().manual_seed(0)
    turn = torch.tensor([[0.8, -0.6, 0.0], [0.6, 0.8, 0.0], [0.0, 0.0, 1.0]])
    slab = torch.rand(1, 400, 3, generator=generator) * torch.tensor([0.8, 0.3, 0.05]) - torch.tensor([0.4, 0.15, 0.0])
    legs = slab.clone()
    legs[..., 2] -= 1.0
    points = torch.cat([slab, legs], 1) @ turn.T
    (start,) = kmeans_starts(points, [2], frames=turn[None], exponent=0.2)
    assert torch.equal(start.rotation[0, 0], turn) and torch.equal(start.rotation[0, 1], turn)
    assert (start.exponents == 0.2).all()
    heights = sorted(start.translation[0, :, 2].tolist())
    assert abs(heights[0] + 0.975) < 0.02 and abs(heights[1] - 0.025) < 0.02
    torch.testing.assert_close(start.scale[0, :, 0], torch.full((2,), 0.38), atol=0.03, rtol=0)
