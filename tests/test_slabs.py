"""Flat things lying level fitted as one level box (sq2img.decompose.scenes.slabs)."""

import numpy as np
import pytest

from sq2img.decompose.scenes.slabs import flat_box


def _rug(rng, width=2.0, depth=1.2, thickness=0.01, turn=20.0, noise=0.002):
    """A rug's scan: its top (and the thin edges), turned ``turn`` degrees about z, centred at (0.5, -0.3)."""
    top = np.c_[
        rng.uniform(-width / 2, width / 2, 4000), rng.uniform(-depth / 2, depth / 2, 4000), np.full(4000, thickness)
    ]
    edge = np.c_[rng.uniform(-width / 2, width / 2, 100), np.full(100, depth / 2), rng.uniform(0, thickness, 100)]
    points = np.concatenate([top, edge]) + rng.normal(0, noise, (4100, 3))
    a = np.radians(turn)
    rotation = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    return points @ rotation.T + (0.5, -0.3, 0.0)


def test_a_rug_is_one_level_box_with_its_top_at_the_scanned_top():
    rug = _rug(np.random.default_rng(0))
    box = flat_box(rug, (0, 0, 1))
    assert box is not None
    assert np.allclose(box.rotation_matrix[:, 2], (0, 0, 1), atol=1e-9)  # level, not tilted
    top = box.translation[2] + box.scale[2]
    assert top == pytest.approx(0.01, abs=0.002)  # not lifted by the noise
    assert sorted(box.scale[:2]) == pytest.approx([0.6, 1.0], abs=0.02)
    assert box.translation[:2] == pytest.approx((0.5, -0.3), abs=0.02)
    axis = box.rotation_matrix[:2, int(np.argmax(box.scale[:2]))]
    assert abs(axis @ (np.cos(np.radians(20)), np.sin(np.radians(20)))) == pytest.approx(1.0, abs=1e-3)


def test_what_is_not_flat_gets_no_flat_box():
    rng = np.random.default_rng(1)
    cube = rng.uniform(-0.2, 0.2, (3000, 3))
    keyboard = np.c_[rng.uniform(-0.22, 0.22, 2000), rng.uniform(-0.07, 0.07, 2000), rng.uniform(0.0, 0.024, 2000)]
    assert flat_box(cube, (0, 0, 1)) is None
    assert flat_box(keyboard, (0, 0, 1)) is None
    assert flat_box(_rug(rng)[:5], (0, 0, 1)) is None  # too few points to tell
    standing = _rug(rng)[:, [0, 2, 1]]  # a painting: flat, but along a horizontal axis
    assert flat_box(standing, (0, 0, 1)) is None


def test_a_slab_sampled_on_both_faces_keeps_its_top():
    rng = np.random.default_rng(2)
    plan = rng.uniform(-1.5, 1.5, (6000, 2))
    floor = np.c_[plan, np.where(np.arange(6000) % 2 == 0, 0.0, -0.1)]  # a mesh floor's top and bottom
    box = flat_box(floor, (0, 0, 1))
    assert box is not None
    assert box.translation[2] + box.scale[2] == pytest.approx(0.0, abs=1e-6)
    assert box.translation[2] - box.scale[2] == pytest.approx(-0.1, abs=1e-6)
