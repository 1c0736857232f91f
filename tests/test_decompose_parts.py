"""Mesh nodes made of separate surfaces are fitted part by part (issue 12: flat parts as one primitive)."""

import numpy as np
import trimesh

from sq2img.decompose.inputs.read import MIN_PART_POINTS, read_objects, sample_parts
from sq2img.decompose.pipeline import decompose_scene


def _table():
    """A table top (1.2 x 0.8 x 0.04 m) on one leg (0.06 x 0.06 x 0.7 m): two separate boxes."""
    top = trimesh.creation.box((1.2, 0.8, 0.04), transform=trimesh.transformations.translation_matrix([0, 0, 0.72]))
    leg = trimesh.creation.box((0.06, 0.06, 0.7), transform=trimesh.transformations.translation_matrix([0, 0, 0.35]))
    return trimesh.util.concatenate([top, leg])


def test_sample_parts_tells_separate_surfaces_apart():
    points, normals, parts = sample_parts(_table(), 2000, seed=0)
    assert points.shape == normals.shape and parts.shape == (len(points),)
    assert sorted(np.unique(parts)) == [0, 1]
    counts = np.bincount(parts)
    assert counts.min() >= MIN_PART_POINTS  # the leg is a small share of the area but gets enough points
    top = parts == parts[np.argmax(points[:, 2])]
    assert np.all(points[top, 2] > 0.69) and np.all(points[~top, 2] < 0.71)


def test_one_surface_or_too_many_parts_are_sampled_whole():
    assert sample_parts(trimesh.creation.box((1, 1, 1)), 500)[2] is None
    many = trimesh.util.concatenate(
        [
            trimesh.creation.box((0.1,) * 3, transform=trimesh.transformations.translation_matrix([k, 0, 0]))
            for k in range(5)
        ]
    )
    assert sample_parts(many, 500, max_parts=4)[2] is None
    assert len(np.unique(sample_parts(many, 500)[2])) == 5


def test_glb_node_of_parts_becomes_one_box_per_part(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(_table(), node_name="table", geom_name="table")
    scene.add_geometry(
        trimesh.creation.box((0.4, 0.4, 0.4)),
        node_name="crate",
        geom_name="crate",
        transform=trimesh.transformations.translation_matrix([2.0, 0, 0.2]),
    )
    path = tmp_path / "room.glb"
    scene.export(path)
    objects, is_scene = read_objects(path)
    assert is_scene
    by_id = {o.id: o for o in objects}
    assert by_id["crate"].parts is None and len(np.unique(by_id["table"].parts)) == 2
    result = decompose_scene(objects, device="cpu")
    table = next(o for o in result.objects if o.id == "table")
    assert len(table.primitives) == 2
    leg, top = sorted(table.primitives, key=lambda p: max(p.scale))  # semi-axes in the box's own frame
    assert np.allclose(sorted(top.scale), [0.02, 0.4, 0.6], atol=0.015)
    assert np.allclose(sorted(leg.scale), [0.03, 0.03, 0.35], atol=0.015)


def test_exported_scene_with_a_camera_named_as_an_object_reads_back_in_place(tmp_path):
    """The bedroom's "desk" view and its desk: the object keeps its place through export and decompose."""
    from sq2img.interop import export_scene
    from sq2img.scene import load_scene

    scene = load_scene("examples/bedroom.sq.json")
    assert "desk" in scene.cameras and any(o.id == "desk" for o in scene.objects)
    path = export_scene(scene, tmp_path / "bedroom.glb")
    desk = next(o for o in read_objects(path)[0] if o.id == "desk")
    truth = next(o for o in scene.objects if o.id == "desk")
    centres = np.array([p.translation for p in truth.primitives])
    assert np.all(desk.points.min(0) > centres.min(0) - 0.6) and np.all(desk.points.max(0) < centres.max(0) + 0.6)
