"""Carrying an image through the geometry: reprojection, occlusion, the frame's edge, identity."""

import numpy as np
import pytest
from scipy.ndimage import binary_erosion, map_coordinates

from sq2img.camera import Camera
from sq2img.edit.carry import (
    BACKGROUND,
    CARRIED,
    NEW_OBJECT,
    OCCLUDED,
    OUTSIDE,
    REASONS,
    carry,
    object_motion,
    object_motions,
)
from sq2img.errors import Sq2imgError
from sq2img.render import Renderer
from sq2img.scene import Primitive, Scene, SceneObject

SIZE = 96
OFFSET = np.array([0.6, 0.0, 0.0])  # moves the plant clear of the cabinet it hides


def _thing(object_id, scale, translation, exponents=(0.5, 0.5)):
    return SceneObject(object_id, object_id, (Primitive(scale, exponents, translation=translation),))


@pytest.fixture(scope="module")
def scene():
    """A plant in front of a cabinet on a floor; the plant hides part of the cabinet from the camera."""
    return Scene(
        objects=(
            _thing("floor", (2.0, 2.0, 0.05), (0.0, 0.0, -0.05), (0.1, 0.1)),
            _thing("cabinet", (0.6, 0.2, 0.4), (0.0, 0.8, 0.4), (0.2, 0.2)),
            _thing("plant", (0.15, 0.15, 0.3), (0.0, -0.2, 0.3)),
        ),
        cameras={"front": Camera((0.0, -3.0, 1.2), (0.0, 0.0, 0.4), fov_deg=45, width=SIZE, height=SIZE)},
    )


@pytest.fixture(scope="module")
def image():
    """Noise: every pixel differs from its neighbours, so a sample from the wrong place shows."""
    return np.random.default_rng(0).integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def ray():
    with Renderer("raycast") as renderer:
        yield renderer


def _render(renderer, scene, camera=None):
    return renderer.render(scene, camera or scene.cameras["front"], preview=False, normals=False)


def _mask(result, object_id):
    return result.instances == [e["id"] for e in result.instance_ids].index(object_id) + 1


def _world_points(result):
    """(H, W, 3) world metres of each pixel centre, unprojected here independently of sq2img.edit.carry."""
    height, width = result.depth.shape
    v, u = np.mgrid[0:height, 0:width] + 0.5
    x = (u - result.K[0, 2]) / result.K[0, 0] * result.depth
    y = (v - result.K[1, 2]) / result.K[1, 1] * result.depth
    camera = np.stack([x, -y, -result.depth, np.ones_like(x)], axis=-1)  # OpenGL camera axes
    return (camera @ result.camera_to_world.T)[..., :3]


def _project(result, points):
    """Pixel coordinates (u, v) and z-depth of world points (..., 3) in ``result``'s camera."""
    world_to_camera = np.linalg.inv(result.camera_to_world)
    camera = points @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    z = -camera[..., 2]
    u = result.K[0, 0] * camera[..., 0] / z + result.K[0, 2]
    v = result.K[1, 1] * -camera[..., 1] / z + result.K[1, 2]
    return u, v, z


def _bilinear(image, u, v):
    """scipy's bilinear samples of ``image`` at OpenCV pixel coordinates (centres at +0.5)."""
    return np.stack(
        [map_coordinates(image[..., c].astype(np.float64), [v - 0.5, u - 0.5], order=1) for c in range(3)], -1
    )


def test_identity_carries_every_visible_pixel_exactly(ray, scene, image):
    view = _render(ray, scene)
    carried = carry(image, view, scene, view, scene)
    hit = view.instances > 0
    assert np.array_equal(carried.mask, hit) and hit.mean() > 0.5
    assert np.array_equal(carried.image[hit], image[hit])
    assert not carried.image[~hit].any()
    assert np.array_equal(carried.reason, np.where(hit, CARRIED, BACKGROUND))
    assert carried.share == pytest.approx(hit.mean())
    assert carried.counts()["background"] == int((~hit).sum()) and set(carried.counts()) == set(REASONS)


def test_moved_object_equals_the_independently_reprojected_source(ray, scene, image):
    before, moved = scene, scene.move("plant", by=tuple(OFFSET))
    source, target = _render(ray, before), _render(ray, moved)
    carried = carry(image, source, before, target, moved)
    plant = _mask(target, "plant")
    u, v, _ = _project(source, _world_points(target) - OFFSET)  # the plant moved by OFFSET: undo it
    expected = _bilinear(image, u, v)
    interior = binary_erosion(plant, iterations=3)  # away from the silhouette's edge
    assert interior.sum() > 100
    assert carried.mask[interior].mean() > 0.95
    checked = interior & carried.mask
    difference = np.abs(carried.image[checked].astype(np.float64) - expected[checked])
    assert difference.max() <= 2  # the contract; in fact rounding only
    assert difference.mean() < 0.5
    assert not carried.mask[target.instances == 0].any()


def test_a_point_hidden_in_the_source_is_never_carried(ray, scene, image):
    before, moved = scene, scene.move("plant", by=tuple(OFFSET))
    source, target = _render(ray, before), _render(ray, moved)
    carried = carry(image, source, before, target, moved)
    # cabinet pixels now seen whose source pixel showed the plant: hidden there
    hidden = _mask(target, "cabinet") & _mask(source, "plant")
    assert hidden.sum() > 50
    assert not carried.mask[hidden].any()
    assert (carried.reason[hidden] == OCCLUDED).all()
    assert carried.mask[_mask(target, "cabinet") & _mask(source, "cabinet")].mean() > 0.95  # the rest is carried


def test_points_outside_the_source_frame_are_never_carried(ray, scene, image):
    source = _render(ray, scene)
    panned = Camera((0.6, -3.0, 1.2), (0.6, 0.0, 0.4), fov_deg=45, width=SIZE, height=SIZE)
    target = _render(ray, scene, panned)
    carried = carry(image, source, scene, target, scene)
    u, v, z = _project(source, _world_points(target))
    with np.errstate(invalid="ignore"):
        outside = (target.instances > 0) & ((u < 0) | (u >= SIZE) | (v < 0) | (v >= SIZE) | (z <= 0))
    assert outside.sum() > 100
    assert not carried.mask[outside].any()
    assert (carried.reason[outside] == OUTSIDE).all()
    assert carried.mask[(target.instances > 0) & ~outside].mean() > 0.9  # the rest, but for parallax, is carried


def test_new_and_reshaped_objects_have_no_source(ray, scene, image):
    changed = scene.add(_thing("lamp", (0.1, 0.1, 0.3), (-0.7, -0.5, 0.3)))
    plant = changed.object("plant")
    reshaped = Primitive(plant.primitives[0].scale, (1.0, 1.0), translation=plant.primitives[0].translation)
    changed = changed.replace(
        objects=tuple(
            SceneObject("plant", "plant", (reshaped,)) if obj.id == "plant" else obj for obj in changed.objects
        )
    )
    source, target = _render(ray, scene), _render(ray, changed)
    carried = carry(image, source, scene, target, changed)
    fresh = _mask(target, "lamp") | _mask(target, "plant")
    assert fresh.sum() > 50
    assert (carried.reason[fresh] == NEW_OBJECT).all() and not carried.mask[fresh].any()
    assert set(object_motions(scene, changed)) == {"floor", "cabinet"}


@pytest.mark.parametrize(
    "edit",
    [
        lambda s: s.rotate("group", 35),
        lambda s: s.scale("group", (1.5, 0.8, 1.2)),
        lambda s: s.move("group", by=(0.1, -0.2, 0.3)).rotate("group", 20, axis="x"),
    ],
)
def test_an_objects_motion_maps_its_surface_points_onto_the_edited_ones(edit):
    group = SceneObject(
        "group",
        "group",
        (
            Primitive((0.2, 0.1, 0.3), (0.5, 1.0), translation=(0.0, 0.0, 0.3)),
            Primitive((0.1, 0.1, 0.1), (1.0, 1.0), translation=(0.3, 0.1, 0.1)),
        ),
    )
    before = Scene(objects=(group,))
    after = edit(before).object("group")
    motion = object_motion(group, after)
    assert motion is not None
    for old, new in zip(group.primitives, after.primitives, strict=True):
        old_points = old.mesh(8).vertices
        new_points = new.mesh(8).vertices  # the same parametrisation: vertex i is the same surface point
        mapped = old_points @ motion[:3, :3].T + motion[:3, 3]
        np.testing.assert_allclose(mapped, new_points, atol=1e-9)


def test_primitives_that_moved_apart_make_a_reshaped_object():
    pair = SceneObject(
        "pair",
        "pair",
        (Primitive((0.1,) * 3, (1.0, 1.0)), Primitive((0.1,) * 3, (1.0, 1.0), translation=(0.5, 0.0, 0.0))),
    )
    apart = SceneObject(
        "pair", "pair", (pair.primitives[0], Primitive((0.1,) * 3, (1.0, 1.0), translation=(0.7, 0, 0)))
    )
    assert object_motion(pair, apart) is None
    np.testing.assert_array_equal(object_motion(pair, pair), np.eye(4))


def test_a_render_that_does_not_show_its_scene_is_refused(ray, scene, image):
    view = _render(ray, scene)
    with pytest.raises(Sq2imgError, match="`source` render does not match `source_scene`"):
        carry(image, view, scene.delete("plant"), view, scene)
    with pytest.raises(Sq2imgError, match="`source_image` is 48x48 but its render is 96x96"):
        carry(image[:48, :48], view, scene, view, scene)
    with pytest.raises(Sq2imgError, match="uint8 RGB"):
        carry(image.astype(np.float32), view, scene, view, scene)


# -- edit steps that carry, with the tiny pipeline -------------------------------------------------
FAST = ["--steps", "2", "--device", "cpu", "--gl", "raycast", "--size", "64x64", "-q"]
MOVE = "render original\nmove plant by 0.6 0 0\nrender moved\n"


@pytest.fixture(scope="module")
def small_scene(scene):
    camera = scene.cameras["front"]
    return scene.replace(cameras={"front": camera.with_size(64, 64)}, prompt="a plant by a cabinet", seed=3)


@pytest.fixture(scope="module")
def carried_edit(small_scene, tmp_path_factory, tiny_pipeline_args):
    """An edit sequence with ``--carry`` that moves the plant: its output folder."""
    from sq2img.cli import main
    from sq2img.scene import save_scene

    folder = tmp_path_factory.mktemp("carried_edit")
    save_scene(small_scene, folder / "scene.sq.json")
    (folder / "move.sqe").write_text(MOVE)
    argv = ["edit", str(folder / "scene.sq.json"), str(folder / "move.sqe"), "-o", str(folder / "out"), "--carry"]
    assert main(argv + FAST + tiny_pipeline_args) == 0
    return folder / "out"


def _pixels(path, mode="RGB"):
    from PIL import Image

    with Image.open(path) as image:
        return np.asarray(image.convert(mode))


def test_a_carried_step_draws_the_moved_object_from_the_previous_image(carried_edit, small_scene, single_torch_thread):
    original, moved = _pixels(carried_edit / "01_original.png"), _pixels(carried_edit / "02_moved.png")
    layer = _pixels(carried_edit / "02_moved_carried.png", "RGBA")
    mask = _pixels(carried_edit / "02_moved_mask.png", "L")
    kept = layer[..., 3] > 0
    after = small_scene.move("plant", by=tuple(OFFSET))
    with Renderer("raycast") as renderer:
        source, target = _render(renderer, small_scene), _render(renderer, after)
    plant = _mask(target, "plant")
    assert kept[plant].mean() > 0.8  # the plant at its new place is carried, not redrawn
    u, v, _ = _project(source, _world_points(target) - OFFSET)
    expected = _bilinear(original, u, v)
    interior = binary_erosion(plant, iterations=2) & kept
    assert interior.sum() > 20
    assert np.abs(moved[interior].astype(np.float64) - expected[interior]).max() <= 2  # strength 0: the source
    assert np.array_equal(moved[kept], layer[kept][:, :3])  # pasted exactly
    untouched = (mask == 0) & ~kept
    assert np.array_equal(moved[untouched], original[untouched])  # bit for bit outside the edit's region
    assert (mask > 0).any() and not (kept & (mask > 0)).any()  # drawn: where the plant left, not where it is


def test_a_carried_step_records_its_source_and_reproduces_identically(
    carried_edit, tmp_path, tiny_pipeline_args, capsys
):
    from PIL import Image

    from sq2img.cli import main
    from sq2img.metadata import image_sha256, read_metadata

    record = read_metadata(carried_edit / "02_moved.png")
    carried = record["carry"]
    with Image.open(carried_edit / "01_original.png") as source:
        assert carried["sources"] == [["01_original.png"]] and carried["sources_sha256"] == [[image_sha256(source)]]
    assert carried["strength"] == 0 and carried["layers"] == ["02_moved_carried.png"]
    assert 0 < carried["carried_fraction"] < 1
    share = f"{100 * carried['carried_fraction']:.1f}%"
    with Image.open(carried_edit / "02_moved.png") as image:
        assert (
            f'Carry: "Source: 01_original.png, Source hash: {carried["sources_sha256"][0][0][:10]},'
            in image.info["parameters"]
        )
        assert f"Strength: 0, Carried: {share}" in image.info["parameters"]
    capsys.readouterr()
    again = tmp_path / "again"
    assert main(["reproduce", str(carried_edit / "02_moved.png"), "-o", str(again), "-q", *tiny_pipeline_args]) == 0
    assert "(identical pixels" in capsys.readouterr().out
    assert np.array_equal(_pixels(again / "02_moved.png"), _pixels(carried_edit / "02_moved.png"))
    assert (again / "02_moved_carried.png").is_file() and (again / "01_original.png").is_file()
    (again / "02_moved_carried.png").unlink()
    third = tmp_path / "third"
    assert main(["reproduce", str(again / "02_moved.png"), "-o", str(third), *tiny_pipeline_args]) == 2
    error = capsys.readouterr().err.strip()
    assert (
        error.endswith(
            "reproducing it needs its carried layer 02_moved_carried.png beside it; restore it or make the image again"
        )
        and len(error.splitlines()) == 1
    )
    assert not third.exists()


def test_carry_strength_renoises_only_the_carried_pixels(carried_edit, small_scene, tmp_path, tiny_pipeline_args):
    from sq2img.cli import main
    from sq2img.scene import save_scene

    save_scene(small_scene, tmp_path / "scene.sq.json")
    (tmp_path / "move.sqe").write_text(MOVE)
    argv = ["edit", str(tmp_path / "scene.sq.json"), str(tmp_path / "move.sqe"), "-o", str(tmp_path / "out")]
    assert main(argv + ["--carry", "--carry-strength", "0.5", *FAST, *tiny_pipeline_args]) == 0
    exact, renoised = _pixels(carried_edit / "02_moved.png"), _pixels(tmp_path / "out" / "02_moved.png")
    kept = _pixels(carried_edit / "02_moved_carried.png", "RGBA")[..., 3] > 0
    mask = _pixels(carried_edit / "02_moved_mask.png", "L")
    assert np.any(exact[kept] != renoised[kept])  # redrawn at strength 0.5
    assert np.array_equal(exact[(mask == 0) & ~kept], renoised[(mask == 0) & ~kept])  # the rest as before


def test_a_style_change_regenerates_a_carried_step_in_full_and_says_so(
    small_scene, tmp_path, tiny_pipeline_args, capsys
):
    from sq2img.cli import main
    from sq2img.scene import save_scene

    save_scene(small_scene, tmp_path / "scene.sq.json")
    (tmp_path / "move.sqe").write_text(
        'carry on\nrender original\nmove plant by 0.6 0 0\nstyle "oil paint"\nrender moved\n'
    )
    argv = ["edit", str(tmp_path / "scene.sq.json"), str(tmp_path / "move.sqe"), "-o", str(tmp_path / "out")]
    assert main(argv + FAST + tiny_pipeline_args) == 0
    assert "step 2 'moved': full regeneration (style changed)" in capsys.readouterr().out.splitlines()
    assert not (tmp_path / "out" / "02_moved_carried.png").exists()


@pytest.mark.parametrize("strength", ["-0.1", "1.5", "nan"])
def test_carry_strength_outside_0_to_1_is_one_line_and_writes_nothing(
    small_scene, tmp_path, tiny_pipeline_args, capsys, strength
):
    from sq2img.cli import main
    from sq2img.scene import save_scene

    save_scene(small_scene, tmp_path / "scene.sq.json")
    (tmp_path / "move.sqe").write_text(MOVE)
    argv = ["edit", str(tmp_path / "scene.sq.json"), str(tmp_path / "move.sqe"), "-o", str(tmp_path / "out")]
    assert main(argv + ["--carry", "--carry-strength", strength, *FAST, *tiny_pipeline_args]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("sq2img: error: --carry-strength must be a finite number from 0 to 1") and "\n" not in error
    assert not (tmp_path / "out").exists()


# -- views that agree ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def carried_orbit(small_scene, tmp_path_factory, tiny_pipeline_args):
    """``render --orbit 4 --carry`` of the small scene: its output folder."""
    from sq2img.cli import main
    from sq2img.scene import save_scene

    folder = tmp_path_factory.mktemp("carried_orbit")
    save_scene(small_scene, folder / "scene.sq.json")
    argv = ["render", str(folder / "scene.sq.json"), "--orbit", "4", "--carry", "-o", str(folder / "out")]
    assert main(argv + FAST + tiny_pipeline_args) == 0
    return folder / "out"


def _orbit_view(folder, name):
    """A view's render read back from ``render``'s files (depth, instances, camera)."""
    import json
    from types import SimpleNamespace

    from PIL import Image

    camera = json.loads((folder / f"scene_{name}_camera.json").read_text())
    instances = json.loads((folder / f"scene_{name}_instances.json").read_text())["instances"]
    with Image.open(folder / f"scene_{name}_instances.png") as image:
        index = np.asarray(image).astype(np.uint16)
    return SimpleNamespace(
        depth=np.load(folder / f"scene_{name}_depth.npy"),
        instances=index,
        instance_ids=[{"id": entry["id"], "label": entry["label"]} for entry in instances],
        K=np.asarray(camera["K"]),
        camera_to_world=np.asarray(camera["camera_to_world"]),
    )


def test_an_orbits_second_frame_carries_what_the_first_saw(carried_orbit, small_scene, single_torch_thread):
    from sq2img.metadata import read_metadata

    first, second = (next(carried_orbit.glob(f"scene_orbit_0{k}_*seed3.png")) for k in (0, 1))
    assert not next(carried_orbit.glob("scene_orbit_00_*carried.png"), None)  # the first view has no source
    layer = _pixels(next(carried_orbit.glob("scene_orbit_01_*carried.png")), "RGBA")
    source, target = _orbit_view(carried_orbit, "orbit_00"), _orbit_view(carried_orbit, "orbit_01")
    expected = carry(_pixels(first), source, small_scene, target, small_scene)
    kept = layer[..., 3] > 0
    assert np.array_equal(kept, expected.mask) and kept.mean() > 0.05
    image = _pixels(second)
    assert np.array_equal(image[kept], expected.image[kept])  # strength 0: the first frame's pixels
    record = read_metadata(second)["carry"]
    assert record["sources"] == [[first.name]] and record["carried_fraction"] == pytest.approx(kept.mean())


def test_a_carried_view_reproduces_identically(carried_orbit, tmp_path, tiny_pipeline_args, capsys):
    from sq2img.cli import main

    second = next(carried_orbit.glob("scene_orbit_01_*seed3.png"))
    capsys.readouterr()
    assert main(["reproduce", str(second), "-o", str(tmp_path / "again"), "-q", *tiny_pipeline_args]) == 0
    assert "(identical pixels; carried: " in capsys.readouterr().out
    assert np.array_equal(_pixels(tmp_path / "again" / second.name), _pixels(second))


# -- carrying an image drawn by another run: render --carry-from ----------------------------------
@pytest.fixture
def source_folder(carried_orbit, small_scene, tmp_path):
    """A copy of the orbit's first view (image and render files) with its scene beside it: an earlier run."""
    import shutil

    from sq2img.scene import save_scene

    folder = tmp_path / "earlier"
    folder.mkdir()
    for path in carried_orbit.glob("scene_orbit_00_*"):
        if not path.name.endswith("_carried.png"):
            shutil.copy(path, folder / path.name)
    save_scene(small_scene, folder / "scene.sq.json")
    return folder


def test_carry_from_an_earlier_runs_image_into_an_edited_scene(
    source_folder, small_scene, tmp_path, tiny_pipeline_args, capsys, single_torch_thread
):
    """The moved plant and the rest come from the other run's image, reprojected; reproduce is identical."""
    from sq2img.cli import main
    from sq2img.metadata import read_metadata
    from sq2img.render.outputs import read_outputs
    from sq2img.scene import save_scene

    moved = small_scene.move("plant", by=tuple(OFFSET))
    save_scene(moved, tmp_path / "moved.sq.json")
    source = next(source_folder.glob("scene_orbit_00_*seed3.png"))
    out = tmp_path / "out"
    argv = ["render", str(tmp_path / "moved.sq.json"), "--carry-from", str(source), "-o", str(out)]
    assert main(argv + FAST + tiny_pipeline_args) == 0
    image, layer = _pixels(out / "moved_front_seed3.png"), _pixels(out / "moved_front_seed3_carried.png", "RGBA")
    expected = carry(
        _pixels(source), _orbit_view(source_folder, "orbit_00"), small_scene, read_outputs(out, "moved_front"), moved
    )
    kept = layer[..., 3] > 0
    assert np.array_equal(kept, expected.mask) and kept.mean() > 0.05
    assert np.array_equal(image[kept], expected.image[kept])  # strength 0: the other run's pixels
    assert read_metadata(out / "moved_front_seed3.png")["carry"]["sources"] == [[source.name]]
    assert (out / source.name).read_bytes() == source.read_bytes()  # beside its carried image, for reproduce
    capsys.readouterr()
    again = tmp_path / "again"
    assert main(["reproduce", str(out / "moved_front_seed3.png"), "-o", str(again), "-q", *tiny_pipeline_args]) == 0
    assert "(identical pixels; carried: " in capsys.readouterr().out


def _refused(argv, capsys, out):
    """The CLI's exit status 2 with one line on stderr, nothing written: that line."""
    from sq2img.cli import main

    capsys.readouterr()
    assert main(argv) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1, error
    assert not out.exists()
    return error


def test_carry_from_bad_sources_are_one_line_and_write_nothing(
    source_folder, carried_orbit, small_scene, tmp_path, tiny_pipeline_args, capsys
):
    import dataclasses
    import json

    from PIL import Image

    from sq2img.generation.options import SamplingOptions
    from sq2img.scene import save_scene
    from sq2img.views import image_carry_sources

    source = next(source_folder.glob("scene_orbit_00_*seed3.png"))
    scene_file, out = tmp_path / "scene.sq.json", tmp_path / "out"
    save_scene(small_scene, scene_file)
    base = ["render", str(scene_file), "-o", str(out), *FAST, *tiny_pipeline_args]

    def refused(*flags, carried=source):
        return _refused([*base, "--carry-from", str(carried), *flags], capsys, out)

    Image.fromarray(_pixels(source)).save(tmp_path / "plain.png")  # the same pixels, without sq2img metadata
    assert "no sq2img metadata" in refused(carried=tmp_path / "plain.png")
    assert "drawn with style none, this render with 'watercolor'" in refused("--style", "watercolor")
    assert "use the same style" in refused("--style", "watercolor")
    assert "drawn with prompt 'a plant by a cabinet', this render with 'a red room'" in refused(
        "--prompt", "a red room"
    )
    error = refused("--carry-strength", "1.5")
    assert error.startswith("sq2img: error: --carry-strength must be a finite number from 0 to 1")

    renamed = small_scene.replace(
        objects=tuple(dataclasses.replace(obj, id=f"other_{obj.id}") for obj in small_scene.objects)
    )
    save_scene(renamed, tmp_path / "renamed.sq.json")
    others = [*base[:1], str(tmp_path / "renamed.sq.json"), *base[2:], "--carry-from", str(source)]
    assert "are none of" in _refused(others, capsys, out)

    (source_folder / "scene.sq.json").rename(tmp_path / "kept.sq.json")  # the source's scene is not beside it
    save_scene(small_scene.move("plant", by=(0.1, 0, 0)), scene_file)  # and the render's is another version
    assert "neither" in refused() and "put that scene file beside it" in refused()
    save_scene(small_scene, scene_file)
    (tmp_path / "kept.sq.json").rename(source_folder / "scene.sq.json")

    stem = source.name.rsplit("_seed", 1)[0]
    depth = np.load(source_folder / f"{stem}_depth.npy")
    np.save(source_folder / f"{stem}_depth.npy", np.where(depth > 0, depth + 0.5, 0))  # another render's depth
    assert "give another depth than the one it was drawn with" in refused()
    np.save(source_folder / f"{stem}_depth.npy", depth[:32, :32])
    assert "are 32x32, the image 64x64" in refused()
    np.save(source_folder / f"{stem}_depth.npy", depth)
    instances = json.loads((source_folder / f"{stem}_instances.json").read_text())
    instances["instances"][0]["id"] = "rug"
    (source_folder / f"{stem}_instances.json").write_text(json.dumps(instances))
    assert "show objects ['rug'" in refused()
    for path in source_folder.glob(f"{stem}_*"):  # no render files: rendered again from its scene, and it works
        if path.suffix != ".png" or "instances" in path.name:
            path.unlink()
    (found,) = image_carry_sources([source], scene_file, SamplingOptions(prompt="a plant by a cabinet", seed=3))
    assert np.array_equal(found.result.instances, _orbit_view(carried_orbit, "orbit_00").instances)
    assert found.names == [source.name] and np.array_equal(_pixels(source), np.asarray(found.images[0]))
