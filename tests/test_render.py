"""Depth rendering: exact depths, GL against the ray caster, encodings, files and the depth command."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from sq2img.camera import Camera
from sq2img.cli import main
from sq2img.errors import Sq2imgError
from sq2img.render import Renderer, control_image, depth_millimetres, select_cameras, write_outputs
from sq2img.render import platform as gl_platform
from sq2img.scene import Primitive, Scene, SceneObject, load_scene

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
# PyOpenGL binds one platform per process: reuse the one other tests bound, else pick as "auto" does
GL = gl_platform.bound_platform() or ("egl" if gl_platform.gpu_egl_device_count() else "osmesa")
SPHERE = (1.0, 1.0)
BOX = (0.1, 0.1)


pytestmark = pytest.mark.usefixtures("single_torch_thread")  # the ray caster runs many small kernels


def one_object_scene(scale, exponents, translation=(0.0, 0.0, 0.0), units="m"):
    primitive = Primitive(tuple(scale), tuple(exponents), (1.0, 0.0, 0.0, 0.0), tuple(translation))
    return Scene(objects=(SceneObject("thing", "thing", (primitive,)),), units=units)


def test_sphere_centre_depth(renderer):
    scene = one_object_scene((1, 1, 1), SPHERE)
    camera = Camera((0.0, -3.0, 0.0), (0.0, 0.0, 0.0), 40.0, 129, 129)  # odd size: a pixel centre on the axis
    result = renderer.render(scene, camera, preview=False)
    assert result.depth.dtype == np.float32 and result.depth.shape == (129, 129)
    assert result.depth[64, 64] == pytest.approx(2.0, abs=1e-3)
    assert result.depth[0, 0] == 0 and result.instances[0, 0] == 0


def test_depth_is_metric_for_scenes_in_centimetres(renderer):
    scene = one_object_scene((100, 100, 100), SPHERE, units="cm")
    camera = Camera((0.0, -300.0, 0.0), (0.0, 0.0, 0.0), 40.0, 65, 65)
    result = renderer.render(scene, camera, preview=False)
    assert result.depth[32, 32] == pytest.approx(2.0, abs=1e-3)
    assert result.camera_to_world[:3, 3] == pytest.approx([0.0, -3.0, 0.0])
    assert result.far < 10 and result.near > 0


def test_box_face_is_an_exact_plane(renderer):
    scene = one_object_scene((1, 1, 1), BOX)
    camera = Camera((0.0, -4.0, 0.0), (0.0, 0.0, 0.0), 50.0, 96, 96)
    depth = renderer.render(scene, camera, preview=False).depth
    face = depth[33:63, 33:63]  # |x|, |z| < 0.44: the flat middle of the face y = -1, 3 in front of the camera
    assert np.abs(face - 3.0).max() < 1e-5  # z-depth, not ray length: constant over the plane


def test_object_on_positive_x_appears_on_the_right(renderer):
    scene = one_object_scene((0.3, 0.3, 0.3), SPHERE, translation=(1.0, 4.0, 0.0))
    camera = Camera((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 60.0, 64, 48)  # looks along +y, z up
    hit = renderer.render(scene, camera, preview=False).depth > 0
    rows, cols = np.nonzero(hit)
    assert cols.min() > 32  # right half
    assert abs(rows.mean() - 23.5) < 1.5  # on the horizon
    camera_up = Camera((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 60.0, 64, 48)
    raised = one_object_scene((0.3, 0.3, 0.3), SPHERE, translation=(0.0, 4.0, 1.0))
    rows, _ = np.nonzero(renderer.render(raised, camera_up, preview=False).depth > 0)
    assert rows.max() < 24  # +z is up in the image


def test_instance_ids_match_the_objects_hit(renderer):
    left = SceneObject("left_box", "box", (Primitive((0.5, 0.5, 0.5), BOX, translation=(-0.8, 0.0, 0.0)),))
    right = SceneObject("right_ball", "ball", (Primitive((0.5, 0.5, 0.5), SPHERE, translation=(0.8, 0.0, 0.0)),))
    scene = Scene(objects=(left, right))
    camera = Camera((0.0, -5.0, 0.0), (0.0, 0.0, 0.0), 40.0, 96, 64)
    result = renderer.render(scene, camera)
    assert result.instances.dtype == np.uint16
    assert result.instance_ids == [{"id": "left_box", "label": "box"}, {"id": "right_ball", "label": "ball"}]
    assert result.instances[32, 30] == 1 and result.instances[32, 66] == 2
    assert set(np.unique(result.instances)) == {0, 1, 2}
    assert np.array_equal(result.instances > 0, result.depth > 0)
    assert result.color.shape == (64, 96, 3) and result.color.dtype == np.uint8
    assert tuple(result.color[0, 0]) == (255, 255, 255)  # background of the preview


@pytest.mark.parametrize("name", ["living_room", "corner"])
def test_gl_agrees_with_the_ray_caster_on_the_examples(name, gl, ray):
    scene = load_scene(EXAMPLES / f"{name}.sq.json")
    assert len(scene.cameras) >= 2
    for camera in scene.cameras.values():
        camera = camera.with_size(128, 128)
        a = gl.render(scene, camera, preview=False)
        b = ray.render(scene, camera, preview=False)
        hit_a, hit_b = a.depth > 0, b.depth > 0
        assert np.mean(hit_a == hit_b) >= 0.999
        both = hit_a & hit_b
        depth_range = b.depth[hit_b].max() - b.depth[hit_b].min()
        assert np.median(np.abs(a.depth - b.depth)[both]) < 1e-3 * depth_range
        assert np.mean(a.instances == b.instances) > 0.98  # ids differ only along outlines
        assert a.K == pytest.approx(b.K) and a.camera_to_world == pytest.approx(b.camera_to_world)


def test_gl_converges_to_the_ray_caster_on_rotated_primitives(ray):
    rotation = tuple(np.array([0.9, 0.3, -0.2, 0.25]) / np.linalg.norm([0.9, 0.3, -0.2, 0.25]))
    shapes = [((1.0, 0.6, 0.4), (0.3, 0.3), (0.2, 0.1, 0.3)), ((0.5, 0.3, 0.6), (1.0, 1.7), (-0.9, 0.4, -0.2))]
    objects = tuple(
        SceneObject(f"shape_{i}", "shape", (Primitive(scale, exponents, rotation, centre),))
        for i, (scale, exponents, centre) in enumerate(shapes)
    )
    scene = Scene(objects=objects)
    camera = Camera((0.5, -6.0, 2.0), (0.0, 0.0, 0.0), 40.0, 120, 90)
    b = ray.render(scene, camera, preview=False)
    with Renderer(GL, resolution=96, level_of_detail=False) as fine:
        a = fine.render(scene, camera, preview=False)
    hit_a, hit_b = a.depth > 0, b.depth > 0
    assert np.mean(hit_a == hit_b) >= 0.999
    assert np.median(np.abs(a.depth - b.depth)[hit_a & hit_b]) < 5e-4  # metres, for 1 m shapes
    assert np.mean(a.instances == b.instances) >= 0.998


def test_ray_caster_gauge_matches_the_inside_outside_function():
    from sq2img.decompose.fit.geometry import log_inside_outside
    from sq2img.render.raycast import _gauge_log

    generator = torch.Generator().manual_seed(0)
    points = torch.randn(500, 3, generator=generator, dtype=torch.float64)
    scale = torch.rand(500, 3, generator=generator, dtype=torch.float64) + 0.05
    exponents = torch.rand(500, 2, generator=generator, dtype=torch.float64) * 1.95 + 0.05
    expected = 0.5 * exponents[:, 0] * log_inside_outside(points, scale, exponents)
    assert torch.allclose(_gauge_log(points, scale, exponents), expected, atol=1e-12)


def test_editing_one_object_remeshes_only_it():
    scene = load_scene(EXAMPLES / "living_room.sq.json")
    camera = scene.cameras["front"].with_size(64, 64)
    with Renderer(GL) as renderer:
        renderer.render(scene, camera, preview=False)
        before = renderer.meshings
        renderer.render(scene, camera, preview=False)
        assert renderer.meshings == before
        moved = scene.move("plant", by=(0.0, 0.0, 0.001))  # too small to change the level of detail
        renderer.render(moved, camera, preview=False)
        assert renderer.meshings - before == len(scene.object("plant").primitives)


def test_empty_scene_renders_background(renderer):
    result = renderer.render(Scene(), Camera((0.0, -3.0, 0.0), (0.0, 0.0, 0.0), 50.0, 16, 8))
    assert result.depth.shape == (8, 16) and not result.depth.any() and not result.instances.any()


@pytest.mark.parametrize("encoding", ["disparity", "linear"])
def test_control_image_is_monotone_in_depth(encoding):
    depth = np.concatenate([np.geomspace(0.3, 40.0, 200), [0.0, np.inf]]).astype(np.float32).reshape(2, 101)
    image = control_image(depth, encoding)
    assert image.shape == (2, 101, 3) and image.dtype == np.uint8
    assert np.array_equal(image[..., 0], image[..., 2])
    flat_depth, level = depth.ravel(), image[..., 0].ravel()
    valid = np.isfinite(flat_depth) & (flat_depth > 0)
    order = np.argsort(flat_depth[valid])
    assert np.all(np.diff(level[valid][order].astype(int)) <= 0)  # farther is never brighter
    assert level[valid][order][0] == 255 and level[valid][order][-1] == 0
    assert np.all(level[~valid] == 0)


def test_disparity_spends_more_levels_on_the_foreground():
    depth = np.linspace(1.0, 10.0, 1000).reshape(1, -1)
    near_half = depth[0] < 5.5
    disparity, linear = control_image(depth, "disparity")[0, :, 0], control_image(depth, "linear")[0, :, 0]
    assert len(np.unique(disparity[near_half])) > len(np.unique(linear[near_half]))
    with pytest.raises(Sq2imgError, match="depth encoding"):
        control_image(depth, "log")


def test_depth_millimetres_round_and_saturate():
    mm = depth_millimetres(np.array([[0.0, 1.2346, 70.0, np.nan, -1.0]]))
    assert mm.dtype == np.uint16 and mm.tolist() == [[0, 1235, 65535, 0, 0]]


def test_write_outputs_writes_every_file(tmp_path, gl):
    scene = load_scene(EXAMPLES / "corner.sq.json")
    result = gl.render(scene, scene.cameras["front"].with_size(80, 60))
    paths = write_outputs(result, tmp_path / "out", "corner_front")
    assert set(paths) == {"depth", "depth16", "control", "instances", "instances_json", "preview", "camera"}
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(p.name for p in paths.values())
    depth = np.load(paths["depth"])
    assert depth.dtype == np.float32 and np.array_equal(depth, result.depth)
    mm = np.array(Image.open(paths["depth16"]))
    assert mm.shape == (60, 80) and np.abs(mm / 1000.0 - depth).max() <= 5e-4
    assert np.array_equal(np.array(Image.open(paths["instances"])), result.instances)
    control = np.array(Image.open(paths["control"]))
    assert control.shape == (60, 80, 3) and control.dtype == np.uint8
    instances = json.loads(paths["instances_json"].read_text())["instances"]
    assert [entry["id"] for entry in instances] == scene.ids
    assert sum(entry["pixels"] for entry in instances) == int((result.instances > 0).sum())
    camera = json.loads(paths["camera"].read_text())
    assert np.allclose(camera["K"], result.K) and camera["width"] == 80 and camera["height"] == 60
    assert 0 < camera["near"] < camera["far"]


def test_select_cameras():
    scene = load_scene(EXAMPLES / "living_room.sq.json")
    assert [name for name, _ in select_cameras(scene)] == ["front"]
    assert [name for name, _ in select_cameras(scene, all_cameras=True)] == list(scene.cameras)
    views = select_cameras(scene, names=["corner", "front", "corner"], view="auto", orbit=3, size="320x240")
    assert [name for name, _ in views] == ["corner", "front", "auto", "orbit_00", "orbit_01", "orbit_02"]
    assert all((c.width, c.height) == (320, 240) for _, c in views)
    assert [name for name, _ in select_cameras(scene.replace(cameras={}))] == ["auto"]
    with pytest.raises(Sq2imgError, match="did you mean 'front'"):
        select_cameras(scene, names=["frnt"])
    for bad in ("512", "0x10", "axb"):
        with pytest.raises(Sq2imgError, match="size"):
            select_cameras(scene, size=bad)


def test_backend_choice_and_missing_libraries(monkeypatch):
    monkeypatch.setenv("SQ2IMG_GL", "raycast")
    assert gl_platform.resolve_backend(None) == "raycast"
    assert gl_platform.resolve_backend("OSMesa") == "osmesa"
    assert gl_platform.resolve_backend("auto") == "raycast"
    monkeypatch.setenv("SQ2IMG_GL", "vulkan")
    with pytest.raises(Sq2imgError, match="unknown GL backend 'vulkan' \\(from SQ2IMG_GL\\)"):
        gl_platform.resolve_backend(None)
    monkeypatch.setenv("SQ2IMG_GL", "raycast")
    assert gl_platform.resolve_backend("osmesa") == "osmesa"  # an explicit choice wins over the variable
    monkeypatch.delenv("SQ2IMG_GL")
    assert gl_platform.resolve_backend("auto") in ("egl", "osmesa")
    monkeypatch.setattr(gl_platform, "_load_library", lambda platform: None)
    with pytest.raises(Sq2imgError, match=f"apt-get install {gl_platform.DEBIAN_PACKAGES[GL]}"):
        gl_platform.import_pyrender(GL)


def test_depth_command_writes_every_file(tmp_path, capsys):
    scene = EXAMPLES / "living_room.sq.json"
    status = main(["depth", str(scene), "--all-cameras", "--size", "48x32", "-o", str(tmp_path), "--gl", GL])
    assert status == 0
    cameras = list(load_scene(scene).cameras)
    suffixes = [
        "depth.npy",
        "depth16.png",
        "control.png",
        "normal.png",
        "seg.png",
        "seg.json",
        "instances.png",
        "instances.json",
        "preview.png",
        "camera.json",
    ]
    expected = {f"living_room_{c}_{s}" for c in cameras for s in suffixes}
    assert {p.name for p in tmp_path.iterdir()} == expected
    out = capsys.readouterr().out
    assert all(f"living_room_{c}_" in out for c in cameras)
    assert np.load(tmp_path / "living_room_front_depth.npy").shape == (32, 48)


def test_egl_backend_matches_osmesa(tmp_path):
    # a separate process: PyOpenGL binds one platform per process, and this one uses OSMesa
    scene = EXAMPLES / "corner.sq.json"
    outputs = {}
    for backend in ("egl", "osmesa"):
        command = [
            sys.executable,
            "-m",
            "sq2img",
            "depth",
            str(scene),
            "--size",
            "64x48",
            "-o",
            str(tmp_path / backend),
        ]
        done = subprocess.run([*command, "--gl", backend], capture_output=True, text=True, timeout=120)
        if backend == "egl" and done.returncode == 2:
            pytest.skip(f"no EGL here: {done.stderr.strip()}")
        assert done.returncode == 0, done.stderr
        outputs[backend] = np.load(tmp_path / backend / "corner_front_depth.npy")
    assert np.abs(outputs["egl"] - outputs["osmesa"]).max() < 1e-4


def test_depth_command_unknown_camera_is_one_line(tmp_path, capsys):
    status = main(["depth", str(EXAMPLES / "corner.sq.json"), "--camera", "sid", "-o", str(tmp_path)])
    assert status == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "unknown camera 'sid'" in err and "did you mean 'side'" in err and "corner.sq.json" in err
    assert not any(tmp_path.iterdir())


def _wall_back_share(scene, camera, result):
    """Share of the scene pixels showing a wall from outside the room (the eye on its far side from the room)."""
    centre = scene.bounds().mean(axis=0)
    eye = np.asarray(camera.position)
    share = 0.0
    for index, obj in enumerate(scene.objects, start=1):
        if obj.label != "wall":
            continue
        box = scene.bounds([obj.id])
        thin = int(np.argmin((box[1] - box[0])[:2]))  # z-up: the wall's thin horizontal axis
        wall = box.mean(axis=0)[thin]
        if (eye[thin] - wall) * (centre[thin] - wall) < 0:  # eye and room on opposite sides
            share += float((result.instances == index).sum())
    return share / max(1, int((result.instances > 0).sum()))  # of what the view shows


def test_orbit_views_of_a_room_look_from_inside_it(ray):
    scene = load_scene(EXAMPLES / "corner.sq.json")
    inside = select_cameras(scene, orbit=8, size=(64, 64))
    outside = select_cameras(scene, orbit=8, size=(64, 64), orbit_from="outside")
    shares = [_wall_back_share(scene, camera, ray.render(scene, camera, preview=False)) for _, camera in inside]
    assert max(shares) < 0.5, shares  # none of the views is mostly the backs of walls
    furniture = [i for i, o in enumerate(scene.objects, start=1) if o.label in ("table", "plant")]
    for _, camera in inside:  # in the room, the furniture in view
        instances = ray.render(scene, camera, preview=False).instances
        assert (instances > 0).mean() > 0.5 and np.isin(instances, furniture).any()
    before = [_wall_back_share(scene, camera, ray.render(scene, camera, preview=False)) for _, camera in outside]
    assert sum(share > 0.5 for share in before) >= 3  # what asking for "outside" gives (issue 26: 5 of 8)
    no_walls = scene.replace(objects=tuple(o for o in scene.objects if o.label != "wall"))
    assert select_cameras(no_walls, orbit=2) == select_cameras(no_walls, orbit=2, orbit_from="outside")
    with pytest.raises(Sq2imgError, match="needs walls"):
        select_cameras(no_walls, orbit=2, orbit_from="inside")
