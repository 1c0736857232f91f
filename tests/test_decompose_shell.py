"""The room shell of ``--segment`` and the one-box hypothesis: a synthetic room and a flat slab."""

import numpy as np
import pytest
import torch
import trimesh

from sq2img import superquadric
from sq2img.cli import main
from sq2img.decompose import decompose_object
from sq2img.decompose.scenes.segment import remove_structure
from sq2img.scene import load_scene

torch.set_num_threads(1)

NOISE = 0.003  # metres


def _plane(rng, count, u_range, v_range, place):
    """``count`` noisy points of an axis-aligned rectangle; ``place(u, v, w)`` gives x, y, z columns."""
    u = rng.uniform(*u_range, count)
    v = rng.uniform(*v_range, count)
    return np.stack(place(u, v, rng.normal(0.0, NOISE, count)), 1)


def synthetic_room(seed=0):
    """Floor z=0 (x, y in [0, 4]), walls x=0 and y=0 (2.5 m high) meeting at a corner, a box on the floor.

    The room is the positive octant; each wall is seen from inside only, as a scanner would.
    """
    rng = np.random.default_rng(seed)
    floor = _plane(rng, 4000, (0, 4), (0, 4), lambda u, v, w: (u, v, w))
    wall_x = _plane(rng, 2500, (0, 4), (0, 2.5), lambda u, v, w: (w, u, v))
    wall_y = _plane(rng, 2500, (0, 4), (0, 2.5), lambda u, v, w: (u, w, v))
    box = trimesh.creation.box((0.6, 0.5, 0.4))
    points, faces = trimesh.sample.sample_surface(box, 1600, seed=seed)
    points = points[box.face_normals[faces][:, 2] > -0.5] + [2.0, 2.0, 0.2]  # its bottom rests on the floor
    points = points + rng.normal(0.0, NOISE, points.shape)
    return np.vstack([floor, wall_x, wall_y, points])


def _inside_union(points, objects):
    """(N,) bool: inside some primitive of ``objects``."""
    inside = np.zeros(len(points), bool)
    for obj in objects:
        for prim in obj.primitives:
            local = superquadric.to_local(points, prim.rotation_matrix[None], np.asarray(prim.translation)[None])[0]
            inside |= superquadric.inside_outside(local, prim.scale, prim.exponents) <= 1.0
    return inside


def _inner_face(prim, normal):
    """Offset ``normal . x`` of the face of a thin box facing along ``normal`` (unit, world)."""
    rotation = prim.rotation_matrix
    thin = int(np.argmin(prim.scale))
    return float(normal @ np.asarray(prim.translation) + prim.scale[thin] * abs(rotation[:, thin] @ normal))


@pytest.fixture(scope="module")
def room_scene(tmp_path_factory):
    folder = tmp_path_factory.mktemp("room")
    np.save(folder / "room.npy", synthetic_room())
    before = (folder / "room.npy").read_bytes()
    out = folder / "room.sq.json"
    assert main(["decompose", str(folder / "room.npy"), "--segment", "-o", str(out), "--device", "cpu"]) == 0
    assert (folder / "room.npy").read_bytes() == before  # inputs untouched
    return load_scene(out)


def test_room_shell_has_floor_and_both_walls_each_one_thin_box_on_its_plane(room_scene):
    by_label = {}
    for obj in room_scene.objects:
        by_label.setdefault(obj.label, []).append(obj)
    assert len(by_label["floor"]) == 1 and len(by_label["wall"]) == 2 and "ceiling" not in by_label
    assert {o.id for o in by_label["wall"]} == {"wall_0", "wall_1"} and by_label["floor"][0].id == "floor"
    for obj in by_label["floor"] + by_label["wall"]:
        (prim,) = obj.primitives  # ONE box
        assert min(prim.scale) <= 0.0105 + 1e-9  # thin: max(2 cm, 3 x noise) thick
        assert max(prim.exponents) <= 0.1  # box-like
    assert abs(_inner_face(by_label["floor"][0].primitives[0], np.array([0.0, 0.0, 1.0]))) <= 0.02
    faces = sorted(
        (abs(_inner_face(o.primitives[0], axis)), k)
        for o in by_label["wall"]
        for k, axis in enumerate(np.eye(3)[:2])
        if abs(o.primitives[0].rotation_matrix[:, int(np.argmin(o.primitives[0].scale))] @ axis) > 0.99
    )
    assert [k for _, k in faces] in ([0, 1], [1, 0]) and all(d <= 0.02 for d, _ in faces)


def test_room_shell_joints_are_closed(room_scene):
    shell = [o for o in room_scene.objects if o.label in ("floor", "wall")]
    heights = np.linspace(0.05, 2.4, 48)
    along = np.linspace(0.05, 3.9, 48)
    # 5 mm behind both faces of a joint lies inside the union: the gap is below 1 cm.
    corner = np.c_[np.full(48, -0.005), np.full(48, -0.005), heights]
    wall_floor_x = np.c_[np.full(48, -0.005), along, np.full(48, -0.005)]
    wall_floor_y = np.c_[along, np.full(48, -0.005), np.full(48, -0.005)]
    for joint in (corner, wall_floor_x, wall_floor_y):
        assert _inside_union(joint, shell).all()
    # and the boxes do not poke into the room: points 2 cm in front of every face are outside.
    room = np.c_[np.full(48, 0.02), along, heights]
    assert not _inside_union(room, shell).any()


def test_room_box_is_one_object(room_scene):
    objects = [o for o in room_scene.objects if o.label not in ("floor", "wall", "ceiling")]
    assert len(objects) == 1 and objects[0].id == "object_0"
    prims = objects[0].primitives
    assert len(prims) == 1  # the one-box hypothesis
    centre = np.asarray(prims[0].translation)
    assert np.allclose(centre[:2], [2.0, 2.0], atol=0.05)


def test_a_plane_with_too_few_points_or_too_small_is_not_a_wall():
    rng = np.random.default_rng(1)
    floor = _plane(rng, 3000, (0, 4), (0, 4), lambda u, v, w: (u, v, w))
    small_wall = _plane(rng, 80, (0, 4), (0, 2.5), lambda u, v, w: (w, u, v))  # under 3 % of the points
    narrow = _plane(rng, 800, (0, 0.6), (0, 2.5), lambda u, v, w: (u + 1.0, w + 2.0, v))  # 0.6 m wide
    _, planes = remove_structure(np.vstack([floor, small_wall, narrow]))
    assert [p.label for p in planes] == ["floor"]


def test_no_plane_found_says_so_and_carries_on(tmp_path, capsys):
    rng = np.random.default_rng(2)
    blobs = np.vstack([rng.normal(size=(600, 3)) * 0.2 + [x, 0.0, 0.5] for x in (0.0, 2.0)])
    np.save(tmp_path / "blobs.npy", blobs)
    out = tmp_path / "blobs.sq.json"
    assert main(["decompose", str(tmp_path / "blobs.npy"), "--segment", "-o", str(out), "--no-refine"]) == 0
    stdout = capsys.readouterr().out
    assert "segmented: no floor plane (0 walls, 2 objects): decomposing what was found, with no floor" in stdout
    assert [o.label for o in load_scene(out).objects] == ["object", "object"]


def test_flat_slab_is_one_primitive():
    slab = trimesh.creation.box((1.2, 0.8, 0.03))
    points, _ = trimesh.sample.sample_surface(slab, 4096, seed=0)
    result = decompose_object(points, device="cpu")
    assert len(result.primitives) == 1
    (prim,) = result.primitives
    assert np.allclose(sorted(prim.scale), [0.015, 0.4, 0.6], atol=0.01)


def test_coverage_counts_the_gap_between_two_tiles():
    from sq2img.decompose.fit.coverage import uncovered_share
    from sq2img.decompose.fit.primitives import PrimitiveBatch
    from sq2img.decompose.pipeline import _best_rows

    rng = np.random.default_rng(3)
    points = torch.as_tensor(np.c_[rng.uniform(-0.45, 0.45, (2000, 2)), np.zeros(2000)])[None]
    eye = torch.eye(3, dtype=torch.float64).expand(1, 2, 3, 3)
    exps = torch.full((1, 2, 2), 0.1, dtype=torch.float64)
    tiles = PrimitiveBatch(  # two tiles leaving a 0.1 wide strip of the slab uncovered
        torch.tensor([[[0.2, 0.45, 0.01], [0.2, 0.45, 0.01]]], dtype=torch.float64),
        exps,
        eye,
        torch.tensor([[[-0.25, 0.0, 0.0], [0.25, 0.0, 0.0]]], dtype=torch.float64),
        torch.ones(1, 2, dtype=torch.bool),
        torch.ones(1, 2, dtype=torch.float64),
    )
    slab = tiles.replace(scale=tiles.scale.clone(), translation=tiles.translation.clone())
    slab = slab.replace(active=torch.tensor([[True, False]]))
    slab.scale[0, 0] = torch.tensor([0.45, 0.45, 0.01], dtype=torch.float64)
    slab.translation[0, 0] = 0.0
    tolerance = torch.tensor([0.01], dtype=torch.float64)
    gap = float(uncovered_share(points, tiles, tolerance)[0])
    assert 0.06 < gap < 0.16 and float(uncovered_share(points, slab, tolerance)[0]) == 0.0
    # Equal proxies: the per-primitive cost and the gaps both pick the slab (row 1).
    chamfer = torch.tensor([1e-4, 1e-4])
    active = torch.cat([tiles.active, slab.active])
    assert int(_best_rows(chamfer, active, 2, torch.tensor([gap, 0.0]), 2.0)[0]) == 1


def test_a_plane_through_the_fronts_of_furniture_is_not_a_wall():
    # Three 30 cm wide fronts as tall as the wall in one vertical plane y = 2.5 with nothing behind
    # them: a RANSAC plane 3 m by 2.5 m that bounds the scene and reaches its top, but a few
    # strips, not a sheet.
    rng = np.random.default_rng(3)
    floor = _plane(rng, 3000, (0, 4), (0, 2.6), lambda u, v, w: (u, v, w))
    wall = _plane(rng, 2000, (0, 2.6), (0, 2.5), lambda u, v, w: (w, u, v))
    fronts = [_plane(rng, 400, (x, x + 0.3), (0, 2.5), lambda u, v, w: (u, w + 2.5, v)) for x in (0.5, 1.9, 3.3)]
    points = np.vstack([floor, wall, *fronts])
    _, planes = remove_structure(points)
    assert sorted(p.label for p in planes) == ["floor", "wall"]
    (wall_plane,) = [p for p in planes if p.label == "wall"]
    assert abs(abs(wall_plane.normal[0]) - 1.0) < 0.01  # the real wall x = 0
    _, unchecked = remove_structure(points, min_filled=0.0)
    assert sorted(p.label for p in unchecked) == ["floor", "wall", "wall"]  # the fronts' plane passed before


def test_the_back_of_a_bookshelf_along_an_open_side_is_not_a_wall():
    # A sheet 1.2 m wide and 1.8 m tall at y = 4, where the room has no wall: it bounds the scene
    # and fills its rectangle, but stops well below the walls' top.
    rng = np.random.default_rng(4)
    floor = _plane(rng, 3000, (0, 4), (0, 4), lambda u, v, w: (u, v, w))
    wall = _plane(rng, 2500, (0, 4), (0, 2.5), lambda u, v, w: (w, u, v))
    back = _plane(rng, 1500, (1.0, 2.2), (0, 1.8), lambda u, v, w: (u, w + 4.0, v))
    keep, planes = remove_structure(np.vstack([floor, wall, back]))
    assert sorted(p.label for p in planes) == ["floor", "wall"]
    assert np.mean(keep[-len(back) :]) > 0.95
