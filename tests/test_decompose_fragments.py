"""Joining the fragments of a segmented scene (sq2img.decompose.scenes.fragments) on built clouds."""

import numpy as np
import pytest

from sq2img.decompose.scenes.fragments import FragmentOptions, join_fragments
from sq2img.decompose.scenes.segment import Plane, point_spacing
from sq2img.errors import Sq2imgError
from tests.box_scans import box_scan

DENSITY = 1500.0  # points per square metre
FLOOR = [Plane("floor", np.array([0.0, 0.0, 1.0]), 0.0, np.zeros(0, int))]


def _boxes(boxes, seed=0):
    """Samples of ``boxes`` on the floor z = 0 (none on the floor or inside another box), 2 mm noise;
    and each sample's box."""
    return box_scan(boxes, DENSITY, 0.002, 0.004, lambda samples: samples[:, 2] < 0.004, seed)


def _join(points, labels):
    return join_fragments(points, labels, FLOOR, point_spacing(points))


def _same_partition(a, b):
    """Whether two labellings group the points alike (ids may differ)."""
    pairs = np.unique(np.c_[a, b], axis=0)
    return len(pairs) == len(np.unique(a)) == len(np.unique(b))


def test_rug_scraps_join_the_rug_and_a_floor_scrap_is_dropped():
    rng = np.random.default_rng(1)
    rug = np.c_[rng.uniform([0, 0], [2.0, 1.4], (4200, 2)), np.full(4200, 0.01)]
    # A table on the rug hides the rug under it; the rug shows between its legs, in scraps.
    under = np.all((rug[:, :2] > [0.7, 0.4]) & (rug[:, :2] < [1.3, 1.0]), axis=1)
    scraps = np.all((rug[:, :2] > [0.78, 0.48]) & (rug[:, :2] < [1.22, 0.92]), axis=1)
    seam = (np.abs(rug[:, 0] - 1.0) < 0.03) | (np.abs(rug[:, 1] - 0.7) < 0.03)
    keep = ~under | (scraps & ~seam)
    rug = rug[keep]
    scrap_id = np.where(
        np.all((rug[:, :2] > [0.78, 0.48]) & (rug[:, :2] < [1.22, 0.92]), axis=1),
        1 + (rug[:, 0] > 1.0) + 2 * (rug[:, 1] > 0.7),
        0,
    )
    table, _ = _boxes([((0.7, 0.4, 0.4), (1.3, 1.0, 0.45))])
    table = table[table[:, 2] > 0.41]  # its top, seen from above
    legs = np.concatenate(
        [
            _boxes([((x, y, 0.0), (x + 0.04, y + 0.04, 0.4))], seed=i)[0]
            for i, (x, y) in enumerate([(0.72, 0.42), (1.24, 0.42), (0.72, 0.94), (1.24, 0.94)])
        ]
    )
    floor_scrap = np.c_[rng.uniform([3.0, 3.0], [3.12, 3.12], (40, 2)), np.full(40, 0.005)]
    points = np.concatenate([rug, np.concatenate([table, legs]), floor_scrap])
    points[:, 2] += rng.normal(scale=0.002, size=len(points))
    labels = np.concatenate([scrap_id, np.full(len(table) + len(legs), 5), np.full(40, 6)])
    joined, dropped = _join(points, labels)
    rug_ids = np.unique(joined[: len(rug)])
    assert len(rug_ids) == 1 and rug_ids[0] >= 0  # the scraps are the rug
    assert np.unique(joined[len(rug) : len(rug) + len(table) + len(legs)]).tolist() != rug_ids.tolist()
    assert (joined[-40:] == -1).all() and dropped == 40  # floor, not an object
    assert joined.max() == 1


def test_a_table_top_in_flat_slices_is_one_table():
    top = ((0.0, 0.0, 0.40), (1.2, 0.7, 0.45))
    legs = [((x, y, 0.0), (x + 0.05, y + 0.05, 0.40)) for x in (0.02, 1.13) for y in (0.02, 0.63)]
    points, owner = _boxes([top, *legs])
    upper = (owner == 0) & (points[:, 2] > 0.44)
    lower = (owner == 0) & (points[:, 2] < 0.41)
    inner = np.all((points[:, :2] > [0.06, 0.06]) & (points[:, :2] < [1.14, 0.64]), axis=1)
    # The top's inner faces in slices (left and right half, and the underside), a gap between them.
    labels = np.zeros(len(points), int)
    labels[upper & inner] = np.where(points[upper & inner, 0] < 0.6, 1, 2)
    labels[lower & inner] = 3
    keep = ~(upper & inner & (np.abs(points[:, 0] - 0.6) < 0.02))
    joined, dropped = _join(points[keep], labels[keep])
    assert (joined == 0).all() and dropped == 0


def test_a_sofa_arm_standing_flush_along_its_seat_joins_the_sofa():
    seat = ((0.0, 0.0, 0.0), (1.8, 0.85, 0.45))
    back = ((0.0, 0.65, 0.45), (1.8, 0.85, 0.9))
    arm = ((1.8, 0.0, 0.0), (2.0, 0.85, 0.6))
    points, owner = _boxes([seat, back, arm])
    joined, _ = _join(points, np.where(owner == 2, 1, 0))
    assert (joined == 0).all()


def test_real_separate_objects_stay_apart():
    objects = [
        ((0.0, 0.0, 0.0), (1.4, 2.0, 0.5)),  # bed
        ((1.4, 1.55, 0.0), (1.85, 2.0, 0.6)),  # nightstand touching its side
        ((1.55, 1.7, 0.6), (1.7, 1.85, 0.95)),  # lamp on the nightstand
        ((3.0, 0.0, 0.0), (3.9, 0.3, 0.08)),  # bookshelf: its bottom board on a plinth,
        ((3.0, 0.0, 0.08), (3.02, 0.3, 0.9)),  # sides
        ((3.88, 0.0, 0.08), (3.9, 0.3, 0.9)),
        ((3.0, 0.0, 0.45), (3.9, 0.3, 0.47)),  # middle board
        ((3.02, 0.02, 0.47), (3.5, 0.24, 0.7)),  # books on the middle board, against a side
        ((3.5, 0.02, 0.08), (3.88, 0.24, 0.3)),  # books on the bottom board, against the other
        ((5.0, 0.0, 0.70), (6.2, 0.8, 0.75)),  # table top
        *[((x, y, 0.0), (x + 0.05, y + 0.05, 0.70)) for x in (5.0, 6.15) for y in (0.0, 0.75)],
        ((5.4, 0.3, 0.40), (5.85, 0.75, 0.45)),  # a chair's seat tucked under the table,
        ((5.4, 0.75, 0.45), (5.85, 0.8, 0.65)),  # its back, under the top
        *[((x, y, 0.0), (x + 0.04, y + 0.04, 0.40)) for x in (5.4, 5.81) for y in (0.3, 0.71)],
    ]
    points, owner = _boxes(objects)
    group = np.array([0, 1, 2, 3, 3, 3, 3, 4, 7, 5, 5, 5, 5, 5, 6, 6, 6, 6, 6, 6])
    labels = group[owner]
    joined, dropped = _join(points, labels)
    assert _same_partition(labels, joined) and dropped == 0


def test_bad_options_say_which():
    with pytest.raises(Sq2imgError, match="reach"):
        FragmentOptions(reach=0)
    with pytest.raises(Sq2imgError, match="along"):
        FragmentOptions(along=1.5)


def test_one_cluster_or_none_is_left_as_it_is():
    points = np.random.default_rng(0).uniform(size=(50, 3))
    for labels in (np.zeros(50, int), np.full(50, -1)):
        joined, dropped = join_fragments(points, labels, FLOOR, 0.05)
        assert (joined == labels).all() and dropped == 0
