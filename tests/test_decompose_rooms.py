"""The procedural room corpus and what its rooms ask of the segmentation and the scan fits (issue 23)."""

import numpy as np
import torch
import trimesh

from sq2img.decompose.scenes import rooms
from sq2img.decompose.scenes.segment import segment_scene

torch.set_num_threads(1)

NOISE = 0.003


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
