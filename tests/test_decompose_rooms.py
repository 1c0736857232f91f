"""The procedural room corpus and what its rooms ask of the segmentation and the scan fits (issue 23)."""

import numpy as np
import pytest
import torch
import trimesh

from sq2img.decompose.scenes import rooms
from sq2img.decompose.scenes.segment import segment_scene

torch.set_num_threads(1)

NOISE = 0.003
UP = (0.0, 0.0, 1.0)


def test_rooms_are_deterministic_and_the_splits_disjoint():
    assert not set(rooms.TUNING_SEEDS) & set(rooms.HELD_OUT_SEEDS)
    for split in (rooms.TUNING_SEEDS, rooms.HELD_OUT_SEEDS):
        assert {rooms.room(s).kind for s in split} == set(rooms.ROOM_KINDS)
        assert {rooms.room(s).scan_mode for s in split} == set(rooms.SCAN_MODES)
    a, b = rooms.room(3), rooms.room(3)
    assert a.scene == b.scene and a.truth == b.truth
    assert rooms.room(4).scene != a.scene
    first, again = rooms.room_scan(a), rooms.room_scan(b)
    assert all(np.array_equal(x, y) for x, y in zip(first, again, strict=True))


def test_every_room_kind_has_its_objects_and_ground_truth():
    for seed in rooms.TUNING_SEEDS[:6]:
        room = rooms.room(seed)
        assert 6 <= len(room.scene.objects) <= 25
        assert [t.id for t in room.truth] == [o.id for o in room.scene.objects]
        for truth, obj in zip(room.truth, room.scene.objects, strict=True):
            assert truth.primitive_count == len(obj.primitives) and truth.label == obj.label
        walls = [t for t in room.truth if t.label == "wall"]
        assert 2 <= len(walls) <= 3  # one or two of four missing
        assert any(t.support not in (None, "floor") for t in room.truth)  # something stands on something
        assert not any(rooms.in_objects(cam.position, room.scene.objects, 0.1) for cam in room.scene.cameras.values())


def test_a_scan_from_scanners_has_occlusion_holes():
    room = rooms.room(0)
    full, _, _ = rooms.room_scan(room, mode="full")
    seen, instance, _ = rooms.room_scan(room, mode="scanners")
    assert len(seen) < 0.9 * len(full)
    floor = [k for k, t in enumerate(room.truth) if t.label == "floor"][0]
    assert (instance == floor).sum() > 100


def _box(size, centre, rng, density=1500, others=()):
    box = trimesh.creation.box(size)
    points = trimesh.sample.sample_surface(box, int(density * box.area), seed=int(rng.integers(2**31)))[0] + centre
    for other_size, other_centre in others:
        points = points[~(np.abs(points - other_centre) < 0.5 * np.asarray(other_size) + 1e-3).all(1)]
    return points + rng.normal(0.0, NOISE, points.shape)


def _floor(rng, count=6000):
    return np.c_[rng.uniform(-2, 2, (count, 2)), rng.normal(0, NOISE, count)]


def _cylinder(radius, height, bottom, rng, density=1500):
    shape = trimesh.creation.cylinder(radius, height, sections=32)
    points = trimesh.sample.sample_surface(shape, int(density * shape.area), seed=int(rng.integers(2**31)))[0]
    return points + [0.0, 0.0, bottom + height / 2] + rng.normal(0.0, NOISE, (len(points), 3))


def _majority(labels):
    ids, counts = np.unique(labels, return_counts=True)
    return int(ids[counts.argmax()]), float(counts.max() / len(labels))


def test_a_rug_is_its_own_object_and_what_stands_on_it_keeps_its_feet():
    rng = np.random.default_rng(0)
    rug_size, sofa, table = (1.6, 1.2, 0.01), ((0.9, 0.5, 0.4), (0.0, 0.45, 0.21)), ((0.6, 0.4, 0.3), (0.0, -0.3, 0.16))
    rug = _box(rug_size, (0.0, 0.0, 0.005), rng, others=(sofa, table))
    rug = rug[rug[:, 2] > 0.005 + NOISE]  # its top and sides: no scan sees its bottom...
    floor = _floor(rng)
    floor = floor[~(np.abs(floor[:, :2]) < np.array(rug_size[:2]) / 2).all(1)]  # ...nor the floor under it
    on_rug = ((rug_size, (0.0, 0.0, 0.005)),)
    parts = [floor, rug, _box(*sofa, rng, others=on_rug), _box(*table, rng, others=on_rug)]
    labels, planes = segment_scene(np.vstack(parts))
    owner = np.repeat(np.arange(len(parts)), [len(p) for p in parts])
    assert [p.label for p in planes] == ["floor"]
    found = [_majority(labels[owner == k]) for k in (1, 2, 3)]
    assert len({f[0] for f in found}) == 3 and min(f[0] for f in found) >= 0  # rug, sofa, table: three objects
    assert all(share > 0.8 for _, share in found)
    for k, (value, _) in zip((1, 2, 3), found, strict=True):
        assert np.mean(owner[labels == value] == k) > 0.9  # and none holds much of another
    # The sofa and table keep their lowest centimetres (their sides from the rug's top up).
    for value, _ in found[1:]:
        assert np.percentile(np.vstack(parts)[labels == value, 2], 1) < 0.03


def test_a_lamp_on_a_nightstand_is_its_own_object():
    rng = np.random.default_rng(1)
    stand = ((0.45, 0.4, 0.55), (0.0, 0.0, 0.275))
    lamp = np.vstack(
        [_cylinder(0.08, 0.03, 0.55, rng), _cylinder(0.015, 0.25, 0.58, rng), _cylinder(0.13, 0.18, 0.83, rng)]
    )
    parts = [_floor(rng), _box(*stand, rng, others=(((1.0, 1.0, 0.02), (0.0, 0.0, -0.01)),)), lamp]  # no bottom
    labels, _ = segment_scene(np.vstack(parts))
    owner = np.repeat(np.arange(len(parts)), [len(p) for p in parts])
    (stand_id, stand_share), (lamp_id, lamp_share) = _majority(labels[owner == 1]), _majority(labels[owner == 2])
    assert stand_id >= 0 and lamp_id >= 0 and stand_id != lamp_id
    assert stand_share > 0.9 and lamp_share > 0.8


def test_the_corpus_bedroom_gets_its_rug_and_its_lamp_back():
    room = rooms.room(0)  # a tuning room: the rug under the bed, the lamp on a nightstand
    points, instance, _ = rooms.room_scan(room)
    labels, _ = segment_scene(points, up=(0.0, 0.0, 1.0))
    for name in ("rug", "lamp"):
        k = next(i for i, t in enumerate(room.truth) if t.id == name)
        value, _ = _majority(labels[instance == k])
        overlap = np.sum((instance == k) & (labels == value)) / np.sum((instance == k) | (labels == value))
        assert value >= 0 and overlap >= 0.5, name


def _ball(rng, radius=0.15, centre=(0.0, 0.0, 0.0), count=3000):
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    return trimesh.sample.sample_surface(sphere, count, seed=int(rng.integers(2**31)))[0] + centre


def _table(rng, at=(0.0, 0.0)):
    """A table's points: a top and four legs (5 boxes), standing at ``at``."""
    x, y = at
    top = ((1.0, 0.6, 0.04), (x, y, 0.72))
    legs = [((0.05, 0.05, 0.7), (x + sx * 0.45, y + sy * 0.25, 0.35)) for sx in (-1, 1) for sy in (-1, 1)]
    parts = [top, *legs]
    return np.vstack([_box(*p, rng, others=[q for q in parts if q is not p]) for p in parts])


def test_a_labelled_rooms_floor_and_walls_become_shell_boxes_and_a_ball_one_primitive():
    from sq2img.decompose.inputs.read import ObjectCloud
    from sq2img.decompose.scenes.scan import decompose_room

    rng = np.random.default_rng(6)
    u, v = rng.uniform(0, 3, 5000), rng.uniform(0, 2.5, 5000)
    floor = np.c_[rng.uniform(0, 3, (6000, 2)), rng.normal(0, NOISE, 6000)]
    floor = floor[~((np.abs(floor[:, 0] - 1.5) < 0.3) & (np.abs(floor[:, 1] - 1.5) < 0.2))]  # under the box
    back = np.c_[u, rng.normal(3, NOISE, 5000), v]
    back = back[~((back[:, 0] > 1.2) & (back[:, 0] < 1.8) & (back[:, 2] < 0.5))]  # a hole behind the box
    objects = [
        ObjectCloud("floor", "floor", floor),
        ObjectCloud("wall_left", "wall", np.c_[rng.normal(0, NOISE, 5000), u, v]),
        ObjectCloud("wall_back", "wall", back),
        ObjectCloud("box", "cabinet", _box((0.6, 0.4, 0.5), (1.5, 1.5, 0.25), rng)),
        ObjectCloud("ball", "ball", _ball(rng, centre=(0.6, 0.6, 0.15)) + rng.normal(0, NOISE, (3000, 3))),
    ]
    scene = decompose_room(objects, device="cpu")
    counts = {o.id: len(o.primitives) for o in scene.objects}
    assert counts == {"floor": 1, "wall_left": 1, "wall_back": 1, "box": 1, "ball": 1}
    wall = next(o for o in scene.objects if o.id == "wall_back").primitives[0]
    assert min(wall.scale) <= 0.05 and sorted(wall.scale)[1] > 1.0  # one thin wall, its hole closed
    assert scene.cameras  # framed as a scene


def test_an_object_gets_the_same_fit_alone_and_beside_others():
    from sq2img.decompose.inputs.read import ObjectCloud
    from sq2img.decompose.scenes.scan import decompose_clusters

    rng = np.random.default_rng(7)
    table = ObjectCloud("table", "table", _table(rng))
    others = [
        ObjectCloud("ball", "ball", _ball(rng, 0.2, (2.0, 0.0, 0.2)) + rng.normal(0, NOISE, (3000, 3))),
        ObjectCloud("desk", "desk", _table(rng, at=(0.0, 2.0))[::2]),
    ]
    alone = decompose_clusters([table], device="cpu").objects[0]
    beside = next(o for o in decompose_clusters([others[0], table, others[1]], device="cpu").objects if o.id == "table")
    assert 1 < len(alone.primitives) <= 7  # the table's parts, not a 12-blob pile
    assert len(alone.primitives) == len(beside.primitives)
    # The same kernels on other batch shapes: equal to float32 rounding, not bit for bit.
    for a, b in zip(alone.primitives, beside.primitives, strict=True):
        assert np.allclose(a.scale, b.scale, atol=1e-3) and np.allclose(a.translation, b.translation, atol=1e-3)


def test_the_view_check_drops_primitives_that_buy_nothing_and_excuses_what_is_hidden():
    from sq2img.decompose.scenes.viewcheck import ViewCheck, fewest_primitives
    from sq2img.scene import Primitive

    rng = np.random.default_rng(8)
    box = Primitive.from_arrays((0.3, 0.2, 0.25), (0.1, 0.1), np.eye(3), (0.0, 0.0, 0.25))
    inside = Primitive.from_arrays((0.1, 0.1, 0.1), (0.5, 0.5), np.eye(3), (0.05, 0.0, 0.25))
    points = _box((0.6, 0.4, 0.5), (0.0, 0.0, 0.25), rng)
    keep, score = fewest_primitives(ViewCheck(points, [box, inside], UP), cost=0.01)
    assert keep.tolist() == [True, False] and score < 0.2
    # A rug's middle is under a box standing on it: the box's points hide the rug's fit there.
    rug = _box((2.0, 1.4, 0.02), (0.0, 0.0, 0.01), rng, density=700)
    rug = rug[~((np.abs(rug[:, 0]) < 0.5) & (np.abs(rug[:, 1]) < 0.4))]
    above = _box((1.0, 0.8, 0.4), (0.0, 0.0, 0.22), rng)
    slab = Primitive.from_arrays((1.0, 0.7, 0.01), (0.1, 0.1), np.eye(3), (0.0, 0.0, 0.01))
    seen = ViewCheck(rug, [slab], UP).disagreement()
    assert ViewCheck(rug, [slab], UP, occluders=above).disagreement() < 0.5 * seen


def test_a_room_object_is_seen_from_the_rooms_middle_and_an_object_there_from_all_sides():
    from sq2img.decompose.scenes.viewcheck import room_views

    rng = np.random.default_rng(9)
    against_wall = _box((1.0, 0.6, 0.9), (0.0, 1.6, 0.45), rng)  # its back at y = 1.9, the wall's face
    views = room_views(against_wall, middle=(0.0, 0.0, 1.25), up=UP)
    assert np.allclose(np.linalg.norm(views, axis=1), 1.0)
    assert np.allclose(views[-1], (0.0, 0.0, -1.0))  # from above
    assert (views[:-1, 1] > 0.3).all() and (views[:-1, 2] < -0.3).all()  # towards the wall, looking down
    middle = room_views(_box((1.0, 0.6, 0.4), (0.1, 0.0, 0.2), rng), middle=(0.0, 0.0, 1.25), up=UP)
    assert len(middle) == 5 and np.allclose(middle[:4, 2], 0.0)  # the four sides and from above


def test_a_cabinet_against_a_wall_is_judged_by_what_the_room_sees_of_it():
    from sq2img.decompose.scenes.scan import wall_samples
    from sq2img.decompose.scenes.viewcheck import ViewCheck, room_views
    from sq2img.scene import Primitive, SceneObject

    rng = np.random.default_rng(10)
    size, centre = np.array([1.0, 0.6, 0.9]), np.array([0.0, 1.6, 0.45])
    points = _box(tuple(size), tuple(centre), rng)
    points = points[points[:, 1] < 1.88]  # the scanners never saw its back, against the wall at y = 1.9
    box = Primitive.from_arrays(0.5 * size, (0.1, 0.1), np.eye(3), centre)
    wall = SceneObject(
        "wall", "wall", (Primitive.from_arrays((2.0, 0.02, 1.25), (0.05, 0.05), np.eye(3), (0, 1.92, 1.25)),)
    )
    occluding = wall_samples([wall])
    assert len(occluding) and np.allclose(occluding[:, 1].mean(), 1.92, atol=0.03)
    alone = ViewCheck(points, [box], UP).disagreement()  # seen from behind the wall: the back is missing
    in_room = ViewCheck(points, [box], UP, occluders=occluding, directions=room_views(points, (0, 0, 1.25), UP))
    assert in_room.disagreement() < 0.05 < 0.1 < alone


def test_the_choice_says_which_fit_each_object_kept_and_why():
    from sq2img.decompose.inputs.read import ObjectCloud
    from sq2img.decompose.scenes.scan import choose_fits

    rng = np.random.default_rng(11)
    ball = ObjectCloud("ball", "ball", _ball(rng, 0.2, (0.0, 0.0, 0.2)) + rng.normal(0, NOISE, (3000, 3)))
    table = ObjectCloud("table", "table", _table(rng, at=(2.0, 0.0)))
    chosen = choose_fits([ball, table], device="cpu")
    assert [c.kind for c in chosen] == ["one part", "box parts"]
    assert len(chosen[0].primitives) == 1 and 1 < len(chosen[1].primitives) <= 7
    for choice in chosen:
        assert {"whole", "one part"} <= set(choice.scores)
        assert choice.scores[choice.kind] == min(choice.scores.values())


def test_a_rug_under_a_sofa_comes_back_as_level_boxes_with_its_top_at_the_scanned_top():
    from sq2img.decompose.fit.boxfit import box_surface_distance
    from sq2img.decompose.inputs.read import ObjectCloud
    from sq2img.decompose.scenes.scan import choose_fits

    rng = np.random.default_rng(3)
    rug_size, sofa = (2.0, 1.4, 0.01), ((0.9, 1.6, 0.4), (0.0, 0.0, 0.21))  # the sofa parts the rug in two
    rug = _box(rug_size, (0.0, 0.0, 0.005), rng, others=(sofa,))
    rug = rug[rug[:, 2] > 0.005 + NOISE]  # its top and sides
    sofa_points = _box(*sofa, rng, others=((rug_size, (0.0, 0.0, 0.005)),))
    clouds = [ObjectCloud("rug", "rug", rug), ObjectCloud("sofa", "sofa", sofa_points)]
    chosen = choose_fits(clouds, device="cpu", occluding=_floor(rng))[0]
    assert chosen.kind in ("flat box", "box parts") and set(chosen.scores) <= {"flat box", "box parts"}
    assert 1 <= len(chosen.primitives) <= 2
    for prim in chosen.primitives:
        assert abs(prim.rotation_matrix[2, 2]) == pytest.approx(1.0, abs=1e-9)  # level
        assert prim.translation[2] + prim.scale[2] == pytest.approx(0.01, abs=0.003)  # its top, not above it
    # The rug's points lie on its boxes' faces, nearer them than the floor 1 cm below them.
    local = [(rug - p.translation) @ p.rotation_matrix for p in chosen.primitives]
    distance = np.min(
        [box_surface_distance(q, np.array(p.scale)) for q, p in zip(local, chosen.primitives, strict=True)], axis=0
    )
    assert np.median(distance) < 0.004 and np.mean(distance < 0.008) > 0.9


def test_the_corpus_office_gets_the_books_off_both_bookshelves():
    room = rooms.room(2)  # a tuning room: a row of books on a board of each of two bookshelves
    points, instance, _ = rooms.room_scan(room)
    labels, _ = segment_scene(points, up=UP)
    found = {}
    for k in [i for i, t in enumerate(room.truth) if t.label in ("books", "bookshelf")]:
        value, _ = _majority(labels[instance == k])
        overlap = np.sum((instance == k) & (labels == value)) / np.sum((instance == k) | (labels == value))
        assert value >= 0 and overlap >= 0.5, room.truth[k].id  # matched as the room benchmarks match
        found[room.truth[k].id] = value
    assert len(set(found.values())) == 4  # two bookshelves, two rows of books: four objects
