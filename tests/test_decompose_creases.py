"""Splitting touching objects at concave creases (sq2img.decompose.scenes.creases) on synthetic scans."""

import numpy as np
import pytest

from sq2img.decompose.scenes import creases
from sq2img.decompose.scenes.segment import point_spacing
from sq2img.errors import Sq2imgError
from tests.box_scans import box_scan

DENSITY = 700.0  # points per square metre, as the room corpus's furniture
# The room: above the floor's 1 cm layer, in front of a wall at y = 2 (its 1 cm layer too).
ROOM = np.array([[0.0, 0.0, 1.0, 0.01], [0.0, -1.0, 0.0, -1.99]])


def _scan(boxes, seed=0):
    """Samples of ``boxes`` standing on the floor z = 0 against the wall y = 2 (none inside another box
    or on the floor or the wall), 3 mm noise; and each sample's box."""
    return box_scan(
        boxes, DENSITY, 0.003, 0.005, lambda samples: (samples[:, 2] < 0.005) | (samples[:, 1] > 1.995), seed
    )


def _split(points):
    return creases.split_at_creases(points, point_spacing(points), floor=0.0, half_spaces=ROOM)


def test_a_nightstand_beside_a_bed_is_its_own_object():
    bed = ((0.0, 0.0, 0.0), (1.4, 2.0, 0.45))
    nightstand = ((1.4, 1.55, 0.0), (1.85, 2.0, 0.6))  # touching the bed's side, taller than it
    points, owner = _scan([bed, nightstand])
    labels = _split(points)
    assert labels.max() == 1
    for k in (0, 1):  # each object is one piece, and the pieces are the objects (a few points at the crease aside)
        ids, counts = np.unique(labels[owner == k], return_counts=True)
        assert counts.max() > 0.9 * (owner == k).sum()
    assert len(set(np.unique(labels[owner == 0])) & set(np.unique(labels[owner == 1]))) <= 2


def test_a_sofa_seat_and_its_back_stay_one_object():
    seat = ((0.0, 0.0, 0.0), (1.8, 0.9, 0.42))
    back = ((0.0, 0.7, 0.42), (1.8, 0.9, 0.85))  # on the seat's rear, not on the floor
    points, _ = _scan([seat, back])
    assert (_split(points) == 0).all()


def test_a_bed_with_its_headboard_stays_one_object():
    frame = ((0.0, 0.0, 0.0), (1.4, 2.0, 0.45))
    headboard = ((0.0, 2.0, 0.0), (1.4, 2.06, 1.0))  # a plate standing on the floor against the frame
    points, _ = _scan([frame, headboard])
    assert (_split(points) == 0).all()


def test_a_box_is_one_object():
    points, _ = _scan([((0.0, 0.0, 0.0), (0.8, 0.5, 0.7))])
    assert (_split(points) == 0).all()


def test_supervoxels_and_their_adjacency():
    points = np.array([[0.01, 0.01, 0.01], [0.02, 0.02, 0.02], [0.11, 0.01, 0.01], [0.51, 0.5, 0.5]])
    cell_of, keys, centroids = creases.supervoxels(points, 0.1)
    assert len(keys) == 3 and cell_of[0] == cell_of[1]
    np.testing.assert_allclose(centroids[cell_of[0]], [0.015, 0.015, 0.015])
    edges = creases.voxel_adjacency(keys)
    assert edges.tolist() == [sorted([cell_of[0], cell_of[2]])]


def test_convex_and_concave_joints():
    # two faces of a box meeting at its top edge (convex) and a top meeting a taller neighbour's side (concave)
    centroids = np.array([[0.0, 0.0, 0.45], [0.05, 0.0, 0.5], [0.1, 0.0, 0.55], [0.15, 0.0, 0.5]])
    normals = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    edges = np.array([[0, 1], [1, 2], [1, 3]])
    joined = creases.convex_edges(centroids, normals, edges, smooth_degrees=20.0, step=0.35, convex_margin=0.2)
    # 0-1: the side below the top's edge, convex; 1-2: the top against a wall rising beside it, concave;
    # 1-3: two tops at one height, flat
    assert joined.tolist() == [True, False, True]


def test_bad_options_say_which():
    with pytest.raises(Sq2imgError, match="voxel"):
        creases.CreaseOptions(voxel=0)
    with pytest.raises(Sq2imgError, match="smooth_degrees"):
        creases.CreaseOptions(smooth_degrees=95)


def test_normals_point_out_of_a_closed_box():
    points, _ = _scan([((0.0, 0.5, 0.0), (0.8, 1.2, 0.7))])
    spacing = point_spacing(points)
    _, _, centroids = creases.supervoxels(points, 2.5 * spacing)
    normals = creases.fitted_normals(points, centroids, 10)
    blocked, origin, cell = creases.blocked_cells(points, 1.5 * spacing, 4 * spacing, ROOM)
    normals, open_ = creases.orient_normals(centroids, normals, blocked, origin, cell, 4 * spacing + cell)
    inner = np.all((centroids[:, :2] > [0.1, 0.6]) & (centroids[:, :2] < [0.7, 1.1]), axis=1)
    top = inner & (centroids[:, 2] > 0.68)  # the top away from its edges
    front = (centroids[:, 1] < 0.52) & (centroids[:, 2] > 0.1) & (centroids[:, 2] < 0.6)
    assert open_[top].all() and (normals[top, 2] > 0.9).mean() > 0.9
    assert (normals[front, 1] < 0).mean() > 0.9  # the front faces the room, away from the wall


def _pieces(labels, owner):
    """The label holding most of each box's points (list of int)."""
    return [int(np.bincount(labels[owner == k]).argmax()) for k in range(int(owner.max()) + 1)]


def test_a_desk_on_the_legs_the_scan_shows_beside_a_cabinet_is_its_own_object():
    # A desk's top with only its two far legs (the scan hid the near ones), its edge on a filing
    # cabinet's side: the top over no part of the cabinet is not the cabinet's.
    cabinet = ((1.4, 1.3, 0.0), (1.85, 1.9, 0.7))
    top = ((0.0, 1.25, 0.7), (1.4, 1.95, 0.74))
    legs = [((0.03, y, 0.0), (0.08, y + 0.05, 0.7)) for y in (1.28, 1.87)]
    points, owner = _scan([cabinet, top, *legs])
    labels = _split(points)
    cabinet_id, top_id, *leg_ids = _pieces(labels, owner)
    assert cabinet_id != top_id and set(leg_ids) == {top_id}


def test_a_mirror_hung_over_a_cabinet_is_its_own_object():
    cabinet = ((0.0, 1.5, 0.0), (0.8, 2.0, 0.85))
    # On the wall 15 cm over the cabinet's top: one cluster for density clustering, touching nothing.
    mirror = ((0.1, 1.98, 1.0), (0.7, 2.0, 1.4))
    points, owner = _scan([cabinet, mirror])
    cabinet_id, mirror_id = _pieces(_split(points), owner)
    assert cabinet_id != mirror_id
