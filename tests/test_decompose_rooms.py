"""The procedural room corpus and what its rooms ask of the segmentation and the scan fits (issue 23)."""

import numpy as np
import torch
import trimesh

from sq2img.decompose.scenes import rooms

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
