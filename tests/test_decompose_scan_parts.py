"""Scan clusters as box parts (boxparts.py), the depth check between fits (viewcheck.py), and the
structural planes' own layer (a headboard before a wall, a mirror on it, a shelf above the floor
stay objects; a wall seen past its end keeps its points)."""

import numpy as np
import torch
import trimesh

from sq2img.decompose.inputs.read import ObjectCloud
from sq2img.decompose.scenes.boxparts import box_parts, merged_parts, piece_boxes, squared_boxes, upright_frame
from sq2img.decompose.scenes.scan import PRIMITIVE_COST, decompose_clusters
from sq2img.decompose.scenes.segment import remove_structure
from sq2img.decompose.scenes.viewcheck import view_disagreement
from sq2img.scene import Primitive

torch.set_num_threads(1)

NOISE = 0.003  # metres
UP = (0.0, 0.0, 1.0)


def _box_points(size, centre, density, rng, others=()):
    """Noisy surface points (M, 3) of an axis-aligned box, ``density`` per m^2, without those inside ``others``."""
    box = trimesh.creation.box(size)
    points, _ = trimesh.sample.sample_surface(box, int(density * box.area), seed=int(rng.integers(2**31)))
    points = points + centre
    for other_size, other_centre in others:  # buried in another box of the union: not on the surface
        inside = (np.abs(points - other_centre) < 0.5 * np.asarray(other_size)).all(1)
        points = points[~inside]
    return points + rng.normal(0.0, NOISE, points.shape)


SEAT = ((0.6, 0.6, 0.12), (0.0, 0.0, 0.45))
BACK = ((0.6, 0.1, 0.6), (0.0, 0.35, 0.8))


def _chair(rng, density=2500):
    """An L of two boxes (a seat and a back) and the box (0 or 1) each point came from."""
    seat = _box_points(*SEAT, density, rng, others=[BACK])
    back = _box_points(*BACK, density, rng, others=[SEAT])
    return np.vstack([seat, back]), np.repeat([0, 1], [len(seat), len(back)])


def test_box_parts_cuts_an_l_of_two_boxes_into_them():
    points, source = _chair(np.random.default_rng(0))
    parts = box_parts(points, 0.02, up=UP)
    assert 2 <= parts.max() + 1 <= 4
    for k in range(parts.max() + 1):  # every part lies on one of the two boxes
        assert np.bincount(source[parts == k], minlength=2).max() >= 0.95 * np.sum(parts == k)


def test_box_parts_leaves_one_box_whole():
    points = _box_points((0.8, 0.4, 0.5), (0.0, 0.0, 0.25), 2500, np.random.default_rng(1))
    assert (box_parts(points, 0.02, up=UP) == 0).all()


def test_upright_frame_turns_about_up_only():
    turn = np.radians(30.0)
    rotation = np.array([[np.cos(turn), -np.sin(turn), 0], [np.sin(turn), np.cos(turn), 0], [0, 0, 1]])
    points = _box_points((1.0, 0.3, 0.5), (0.0, 0.0, 0.0), 2500, np.random.default_rng(2)) @ rotation.T
    frame = upright_frame(points, UP)
    assert np.allclose(frame[:, 2], UP)
    assert abs(abs(frame[:, 0] @ rotation[:, 0]) - 1.0) < 1e-3 or abs(abs(frame[:, 0] @ rotation[:, 1]) - 1.0) < 1e-3


def test_view_disagreement_prefers_the_box_a_camera_sees_right():
    size, centre = (0.8, 0.5, 0.4), np.array([0.0, 0.0, 0.2])
    points = _box_points(size, centre, 2500, np.random.default_rng(3))
    half = 0.5 * np.asarray(size)
    tilt = np.radians(20.0)
    tilted = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    right = Primitive.from_arrays(half, (0.1, 0.1), None, centre)
    wrong = Primitive.from_arrays(half, (0.1, 0.1), tilted, centre)
    assert view_disagreement(points, [right], UP) < 0.1 < view_disagreement(points, [wrong], UP)
    assert view_disagreement(points, [], UP) == 1.0


def test_a_chair_cluster_keeps_the_fit_that_agrees_with_its_points():
    points, _ = _chair(np.random.default_rng(4), density=1500)
    cloud = ObjectCloud("object_0", "object", points)
    with_parts = decompose_clusters([cloud], up="z", device="cpu")
    whole = decompose_clusters([cloud], up="z", parts=False, device="cpu")
    (obj,) = with_parts.objects
    assert obj.id == "object_0" and with_parts.cameras == {}

    # The choice counts PRIMITIVE_COST per primitive: 12 k-means blobs agree no better than the two boxes.
    def score(primitives):
        return view_disagreement(points, list(primitives), UP) + PRIMITIVE_COST * len(primitives)

    assert score(obj.primitives) <= score(whole.objects[0].primitives)
    assert view_disagreement(points, list(obj.primitives), UP) < 0.15


def _floor_and_wall(rng):
    """Floor z=0 over [0, 4]^2 and a wall x=0 (2.5 m high), seen from inside."""
    u, v = rng.uniform(0, 4, (2, 6000))
    floor = np.c_[u, v, rng.normal(0, NOISE, 6000)]
    u, v = rng.uniform(0, 4, 4000), rng.uniform(0, 2.5, 4000)
    wall = np.c_[rng.normal(0, NOISE, 4000), u, v]
    return floor, wall


def test_a_headboard_two_centimetres_before_a_wall_is_not_the_wall():
    rng = np.random.default_rng(5)
    floor, wall = _floor_and_wall(rng)
    headboard = _box_points((0.04, 1.6, 0.9), (0.04, 2.0, 0.6), 1500, rng)  # back face 2 cm from the wall
    points = np.vstack([floor, wall, headboard])
    keep, planes = remove_structure(points, up=UP)
    (plane,) = [p for p in planes if p.label == "wall"]
    assert np.mean(keep[-len(headboard) :]) > 0.95  # the headboard's points stay object points
    assert np.mean(keep[len(floor) : -len(headboard)]) < 0.02  # the wall's are the wall
    assert abs(np.median(wall @ plane.normal) - 0.0) < 0.005 or abs(plane.offset) < 0.005


def test_a_wall_seen_past_its_end_keeps_all_its_points_and_a_mirror_on_it_stays():
    # Scanners see a wall's end face past an open side and its top edge, up to its 10 cm
    # thickness behind it: the wall is still its whole sheet, upright, and the mirror 2 cm proud
    # of it stays an object.
    rng = np.random.default_rng(8)
    floor, wall = _floor_and_wall(rng)
    end = np.c_[rng.uniform(-0.1, 0.0, 100), np.full(100, 4.0), rng.uniform(0.0, 2.5, 100)]
    top = np.c_[rng.uniform(-0.1, 0.0, 60), rng.uniform(0.0, 4.0, 60), np.full(60, 2.5)]
    stray = np.vstack([end, top]) + rng.normal(0.0, NOISE, (160, 3))
    back = ((0.004, 1.0, 1.0), (0.0, 1.5, 1.5))  # its back face, on the wall, is hidden
    mirror = _box_points((0.02, 0.6, 0.4), (0.01, 1.5, 1.5), 2500, rng, others=[back])
    keep, planes = remove_structure(np.vstack([floor, wall, stray, mirror]), up=UP)
    (plane,) = [p for p in planes if p.label == "wall"]
    assert abs(plane.normal[0]) > 0.99999 and abs(plane.offset) < 0.002
    assert np.mean(keep[len(floor) : len(floor) + len(wall)]) < 0.01  # the wall's own points are the wall
    face = mirror[:, 0] > 0.015
    assert np.mean(keep[-len(mirror) :][face]) > 0.95


def test_a_shelf_a_hand_above_the_floor_is_not_the_floor():
    rng = np.random.default_rng(6)
    floor, wall = _floor_and_wall(rng)
    shelf = _box_points((1.2, 0.8, 0.02), (2.0, 2.0, 0.12), 1500, rng)
    keep, planes = remove_structure(np.vstack([floor, wall, shelf]), up=UP)
    assert [p.label for p in planes].count("floor") == 1
    assert np.mean(keep[-len(shelf) :]) > 0.95


def test_merged_parts_takes_back_cuts_through_one_box():
    points = _box_points((1.6, 0.8, 0.3), (0.0, 0.0, 0.15), 2500, np.random.default_rng(7))
    slabs = np.digitize(points[:, 0], [-0.5, 0.1, 0.6])  # four slabs across the box's length
    pieces = [np.flatnonzero(slabs == k) for k in range(4)]
    (merged,) = merged_parts(points, pieces, 0.02, up=UP)
    assert len(merged) == len(points)


def test_merged_parts_keeps_an_l_of_two_plates_apart():
    rng = np.random.default_rng(8)
    plate = _box_points((0.8, 0.4, 0.01), (0.0, 0.0, 0.005), 2500, rng)
    upright = _box_points((0.8, 0.01, 0.4), (0.0, -0.195, 0.2), 2500, rng)
    points = np.vstack([plate, upright])
    pieces = [np.arange(len(plate)), np.arange(len(plate), len(points))]
    # Both plates lie on the faces of one box: only its empty faces tell that a block is wrong.
    assert len(merged_parts(points, pieces, 0.02, up=UP)) == 2
    assert len(merged_parts(points, pieces, 0.02, up=UP, merge_cost=10.0)) == 1


def test_box_parts_gives_a_table_its_legs_apart():
    rng = np.random.default_rng(9)
    top = ((1.0, 0.6, 0.04), (0.0, 0.0, 0.72))
    legs = [((0.05, 0.05, 0.7), (sx * 0.45, sy * 0.25, 0.35)) for sx in (-1, 1) for sy in (-1, 1)]
    clouds = [_box_points(*top, 2500, rng, others=legs)]
    clouds += [_box_points(*leg, 2500, rng, others=[top]) for leg in legs]
    points, source = np.vstack(clouds), np.repeat(np.arange(5), [len(c) for c in clouds])
    parts = box_parts(points, 0.02, up=UP)
    for k in range(parts.max() + 1):  # no part spans two legs (a block under the top)
        assert np.sum(np.bincount(source[parts == k], minlength=5)[1:] > 50) <= 1
    for leg in range(1, 5):  # each leg mostly one part of its own
        assert np.bincount(parts[source == leg]).max() >= 0.85 * np.sum(source == leg)
    assert 5 <= parts.max() + 1 <= 7


def test_squared_boxes_puts_a_wardrobe_front_on_its_doors_not_its_handles():
    rng = np.random.default_rng(5)
    body = ((0.6, 1.2, 2.0), (0.0, 0.0, 1.0))  # front face at x = 0.3
    handles = [((0.024, 0.04, 0.3), (0.312, y, 1.0)) for y in (-0.06, 0.06)]  # 2.4 cm proud
    points = np.vstack([_box_points(*body, 700, rng)] + [_box_points(*h, 700, rng, others=[body]) for h in handles])
    # The box of the points' robust extent, a degree off upright: what the one-box test gives.
    tilt = np.radians(1.0)
    turn = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(tilt), -np.sin(tilt)], [0.0, np.sin(tilt), np.cos(tilt)]])
    box = Primitive.from_arrays((0.316, 0.6, 1.0), (0.1, 0.1), turn, (0.004, 0.0, 1.0))
    (squared,) = squared_boxes(points, [box], 0.024, UP)
    front = squared.translation[0] + squared.scale[0]
    assert abs(front - 0.3) < 0.004  # on the doors (the handles' face is at 0.324)
    assert abs(squared.translation[0] - squared.scale[0] + 0.3) < 0.004  # and its back on the back
    assert np.allclose(squared.rotation_matrix[:, 2], UP, atol=1e-9)  # stood upright
    assert np.allclose(squared.scale[1:], (0.6, 1.0), atol=0.01)


def test_squared_boxes_leaves_round_primitives_and_thin_legs_whole():
    rng = np.random.default_rng(6)
    leg = ((0.04, 0.04, 0.7), (0.0, 0.0, 0.35))
    points = _box_points(*leg, 2500, rng)
    box = Primitive.from_arrays((0.02, 0.02, 0.35), (0.1, 0.1), None, (0.0, 0.0, 0.35))
    ball = Primitive.from_arrays((0.3, 0.3, 0.3), (1.0, 1.0), None, (2.0, 0.0, 0.3))
    squared, same = squared_boxes(points, [box, ball], 0.024, UP)
    assert same == ball
    assert np.allclose(squared.scale, (0.02, 0.02, 0.35), atol=0.004)  # both faces of a leg kept apart


def test_piece_boxes_gives_a_part_seen_from_one_side_its_box():
    rng = np.random.default_rng(7)
    # A bed frame under its mattress, on the floor, against a wall: only its front face is scanned.
    frame, mattress = ((1.6, 2.0, 0.3), (0.0, 0.0, 0.15)), ((1.5, 1.9, 0.2), (0.0, 0.0, 0.4))
    front = _box_points(*frame, 1500, rng)
    front = front[front[:, 1] < -0.99]
    top = _box_points(*mattress, 1500, rng)
    top = top[(top[:, 2] > 0.31) & (top[:, 1] < 0.94)]
    points = np.vstack([front, top])
    labels = np.repeat([0, 1], [len(front), len(top)])
    boxes = piece_boxes(points, labels, 0.02, UP)
    assert len(boxes) == 2
    for box in boxes:
        assert np.allclose(box.rotation_matrix[:, 2], UP, atol=1e-9) and max(box.exponents) <= 0.1
    low, high = boxes[0].bounds()
    assert low[2] < 0.01 and high[2] > 0.29  # the front face's whole height: to the floor
