"""Region-locked regeneration: change regions, feathering, compositing, and locked edit sequences."""

import json

import numpy as np
import pytest
from PIL import Image

from sq2img.camera import Camera
from sq2img.cli import main
from sq2img.edit import check_script
from sq2img.edit.lock import change_region, composite, feather, full_regeneration_reason
from sq2img.edit.session import CONTACT_SHEET, resolve_cameras, write_edit_sequence
from sq2img.generation import inpaint_pipeline, load_generator
from sq2img.metadata import read_metadata
from sq2img.render import Renderer
from sq2img.scene import Primitive, Scene, SceneObject, save_scene

MARGIN_PX = 3  # in the tests' 64x64 images
MARGIN = MARGIN_PX / 64  # --lock-margin: a fraction of the image's shorter side
FAST = ["--steps", "2", "--device", "cpu", "--gl", "raycast", "--size", "64x64", "-q"]


def _thing(object_id, scale, translation):
    return SceneObject(object_id, object_id, (Primitive(scale, (0.5, 0.5), translation=translation),))


@pytest.fixture(scope="module")
def scene():
    """Floor, table and a plant on it, seen by a 64x64 camera; moving the plant 0.5 clears its old place."""
    return Scene(
        objects=(
            _thing("floor", (2.0, 2.0, 0.05), (0.0, 0.0, -0.05)),
            _thing("table", (0.3, 0.3, 0.2), (0.0, 0.0, 0.2)),
            _thing("plant", (0.12, 0.12, 0.2), (0.0, 0.0, 0.6)),
        ),
        cameras={"front": Camera((0.0, -3.0, 1.2), (0.0, 0.0, 0.4), fov_deg=45, width=64, height=64)},
        prompt="a plant on a table",
        seed=3,
    )


@pytest.fixture(scope="module")
def renders(scene):
    camera = scene.cameras["front"]
    with Renderer("raycast") as renderer:
        return {
            "before": renderer.render(scene, camera, preview=False),
            "moved": renderer.render(scene.move("plant", by=(0.5, 0.0, 0.0)), camera, preview=False),
            "no_table": renderer.render(scene.delete("table"), camera, preview=False),
        }


def _silhouette(result, object_id):
    index = [entry["id"] for entry in result.instance_ids].index(object_id) + 1
    return result.instances == index


def _grown(mask, radius):
    """Binary dilation by a disc, written independently of sq2img.edit.lock (a footprint, not a distance map)."""
    from scipy.ndimage import binary_dilation

    r = int(np.ceil(radius))
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return binary_dilation(mask, structure=np.hypot(x, y) <= radius)


def test_move_region_is_both_silhouettes_plus_the_margin_and_nothing_else(renders):
    before, after = renders["before"], renders["moved"]
    old, new = _silhouette(before, "plant"), _silhouette(after, "plant")
    assert old.any() and new.any() and not (old & new).any()  # the move clears the old place
    region = change_region(before, after, margin_px=MARGIN_PX, objects=["plant"])
    assert np.array_equal(region, _grown(old | new, MARGIN_PX))
    assert np.array_equal(change_region(before, after, margin_px=MARGIN_PX), region)  # the pixels alone say as much
    assert 0.02 < region.mean() < 0.5


def test_deleting_an_object_renumbers_instances_but_marks_only_its_pixels(renders):
    before, after = renders["before"], renders["no_table"]
    region = change_region(before, after, margin_px=0)
    assert np.array_equal(region, _silhouette(before, "table"))  # the plant's index changed, its pixels did not


def test_feather_is_zero_outside_one_deep_inside_and_composite_keeps_zero_weight_pixels():
    region = np.zeros((32, 32), bool)
    region[8:24, 4:28] = True
    weights = feather(region, 4)
    assert weights.dtype == np.float32 and np.all(weights[~region] == 0)
    assert weights[16, 16] == 1.0 and 0 < weights[8, 16] < 1 and np.all((weights >= 0) & (weights <= 1))
    rng = np.random.default_rng(0)
    previous, generated = (rng.integers(0, 256, (32, 32, 3), dtype=np.uint8) for _ in range(2))
    out = composite(previous, generated, weights)
    assert out.dtype == np.uint8 and np.array_equal(out[~region], previous[~region])
    assert np.array_equal(out[weights == 1], generated[weights == 1])


def test_lock_applies_only_when_camera_prompt_style_and_seed_are_unchanged(scene):
    plan = check_script(
        scene,
        'render a\nmove plant by 0.1 0 0\nrender b\nlock on\nrender c\nprompt "a plant on a table"\nrender d\n'
        'style "pink"\nrender e\nseed 4\nrender f\nlock off\nrender g\n',
        cameras=["front"],
    )
    reasons = [full_regeneration_reason(p, s) for p, s in zip([None, *plan], plan, strict=False)]
    assert reasons == ["lock off", "lock off", None, None, "style changed", "seed changed", "lock off"]


def _count_unet_calls(generator):
    """A list that grows by one per UNet forward pass, and the hook's handle (``.remove()`` it)."""
    calls = []
    return calls, generator.pipeline.unet.register_forward_hook(lambda *_: calls.append(1))


def _write_front_sequence(scene, plan, out, generator, **options):
    """``write_edit_sequence`` of ``plan`` from the scene's front camera (ray caster, 2 steps)."""
    cameras, default = resolve_cameras(scene, ("front", scene.cameras["front"]), multiple=8)
    from sq2img.generation.options import SamplingOptions

    sampling = SamplingOptions(**{"steps": 2, **options.pop("sampling", {})})
    with Renderer("raycast") as renderer:
        return write_edit_sequence(
            plan,
            out,
            renderer=renderer,
            cameras=cameras,
            default_camera=default,
            generator=generator,
            sampling=sampling,
            progress=False,
            lock_margin=MARGIN,
            **options,
        )


def test_locked_sequence_keeps_every_pixel_outside_the_region(scene, tmp_path, tiny_pipeline_dir, single_torch_thread):
    generator = load_generator(tiny_pipeline_dir / "model", tiny_pipeline_dir / "controlnet", "cpu", progress=False)
    inpainting = inpaint_pipeline(generator.pipeline)
    assert type(inpainting).__name__ == "StableDiffusionControlNetInpaintPipeline"
    assert inpainting.unet is generator.pipeline.unet and inpainting.controlnet is generator.pipeline.controlnet
    script = 'lock on\nrender original\nmove plant by 0.5 0 0\nrender moved\nrender same\nstyle "pink"\nrender pink\n'
    plan = check_script(scene, script, cameras=["front"])
    calls, hook = _count_unet_calls(generator)
    try:
        written = _write_front_sequence(scene, plan, tmp_path, generator, tile_width=64)
    finally:
        hook.remove()
    assert len(calls) == 3 * 2  # one UNet pass per denoising step of 3 generated steps; the unchanged one adds none
    assert [files.lock["mode"] for files in written] == ["full", "locked", "unchanged", "full"]
    assert written[3].lock["reason"] == "style changed" and written[0].lock["reason"] == "first step"
    assert [files.mask is not None for files in written] == [False, True, False, False]
    original, moved, same, pink = (np.asarray(Image.open(tmp_path / f.images[0])) for f in written)
    mask = np.asarray(Image.open(tmp_path / "02_moved_mask.png"))
    with Renderer("raycast") as renderer:
        before, after = (renderer.render(s.scene, scene.cameras["front"], preview=False) for s in plan[:2])
    region = _grown(_silhouette(before, "plant") | _silhouette(after, "plant"), MARGIN_PX)
    assert np.array_equal(mask > 0, region)
    assert np.array_equal(moved[mask == 0], original[mask == 0])  # bit for bit outside the region
    inside = np.any(moved != original, axis=-1)[mask == 255]
    assert inside.mean() > 0.9  # regenerated where the plant left and arrived
    assert np.array_equal(same, moved) and not np.array_equal(pink[mask == 0], moved[mask == 0])
    record = read_metadata(tmp_path / "02_moved.png")
    assert record["model"]["pipeline"] == "StableDiffusionControlNetInpaintPipeline"
    assert record["edit"]["region_lock"]["mask"] == "02_moved_mask.png"
    assert record["edit"]["region_lock"]["regenerated_fraction"] == pytest.approx(region.mean())
    assert read_metadata(tmp_path / "03_same.png")["edit"]["name"] == "same"
    sheet = np.asarray(Image.open(tmp_path / CONTACT_SHEET))
    outline = np.all(sheet == (255, 40, 40), axis=-1)
    columns = [outline[:, k * 64 : (k + 1) * 64].any() for k in range(4)]
    assert columns == [False, True, False, False]  # the region is outlined on the locked step only


def _scene_file(scene, tmp_path):
    path = tmp_path / "scene.sq.json"
    save_scene(scene, path)
    return path


def test_cli_lock_flag_and_lock_on_in_a_script(scene, tmp_path, tiny_pipeline_args, capsys, single_torch_thread):
    scene_file = _scene_file(scene, tmp_path)
    script = tmp_path / "moves.sqe"
    script.write_text("render original\nmove plant by 0.5 0 0\nrender moved\n")
    out = tmp_path / "flag"
    argv = ["edit", str(scene_file), str(script), "-o", str(out), "--lock", "--lock-margin", "0.05", *FAST]
    assert main(argv + tiny_pipeline_args) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "step 1 'original': full regeneration (first step)" in lines
    locked = [line for line in lines if line.startswith("step 2 'moved': locked, ")]
    assert locked and locked[0].endswith("% of pixels regenerated")
    assert (out / "02_moved_mask.png").is_file()
    record = read_metadata(out / "02_moved.png")["edit"]["region_lock"]
    assert (record["margin"], record["margin_px"], record["feather_px"]) == (0.05, 3.2, 3.2)  # 5% of 64 px

    script.write_text("lock on\nrender original\ncamera auto\nmove plant by 0.5 0 0\nrender moved\n")
    out = tmp_path / "script"
    assert main(["edit", str(scene_file), str(script), "-o", str(out), *FAST, *tiny_pipeline_args]) == 0
    assert "step 2 'moved': full regeneration (camera changed)" in capsys.readouterr().out.splitlines()
    assert not (out / "02_moved_mask.png").exists()
    assert json.loads(Image.open(out / "02_moved.png").info["sq2img"])["edit"]["region_lock"]["mode"] == "full"


@pytest.mark.parametrize("margin", ["-1", "16"])  # 16: a margin in pixels, as before
def test_lock_margin_out_of_range_is_a_user_error(scene, tmp_path, capsys, margin):
    scene_file = _scene_file(scene, tmp_path)
    script = tmp_path / "a.sqe"
    script.write_text("render a\n")
    argv = ["edit", str(scene_file), str(script), "-o", str(tmp_path / "o"), "--lock-margin", margin, "--depth-only"]
    assert main(argv) == 2
    expected = (
        f"sq2img: error: --lock-margin must be a finite number from 0 to 0.5, got {float(margin)}: the margin is a"
        " fraction of the image's shorter side (default 0.03, 15 px at 512)"
    )
    assert capsys.readouterr().err.strip() == expected
    assert not (tmp_path / "o").exists()


def test_the_margin_scales_with_the_image():
    from sq2img.edit.lock import DEFAULT_MARGIN, margin_pixels

    assert margin_pixels(DEFAULT_MARGIN, 512, 512) == pytest.approx(15.36)
    assert margin_pixels(DEFAULT_MARGIN, 128, 128) == pytest.approx(3.84)
    assert margin_pixels(DEFAULT_MARGIN, 768, 512) == margin_pixels(DEFAULT_MARGIN, 512, 512)  # the shorter side


def test_sdxl_base_inpaints_with_the_sdxl_controlnet_inpaint_pipeline(tmp_path, single_torch_thread):
    from conftest import build_tiny_sdxl_pipeline

    from sq2img.edit.lock import regenerate
    from sq2img.generation import Generator

    root = build_tiny_sdxl_pipeline(tmp_path)
    generator = Generator(root / "model", root / "controlnet", device="cpu", progress=False)
    control = np.zeros((64, 64, 3), np.uint8)
    (previous,) = generator.generate(control, "a room", seed=1, steps=2)
    region = np.zeros((64, 64), bool)
    region[16:40, 20:44] = True
    control[region] = 200
    (image,) = regenerate(generator, [previous], control, region, "a room", seed=1, steps=2, feather_px=4)
    assert generator.inpainting_pipeline is generator.inpainting_pipeline  # built once per generator
    record = json.loads(image.info["sq2img"])
    assert record["model"]["pipeline"] == "StableDiffusionXLControlNetInpaintPipeline"
    before, after = np.asarray(previous), np.asarray(image)
    assert np.array_equal(after[~region], before[~region]) and np.any(after[region] != before[region])


def test_each_of_several_images_is_locked_to_its_own_previous_image(
    scene, tmp_path, tiny_pipeline_dir, single_torch_thread
):
    generator = load_generator(tiny_pipeline_dir / "model", tiny_pipeline_dir / "controlnet", "cpu", progress=False)
    plan = check_script(scene, "render a\nmove plant by 0.5 0 0\nrender b\n", cameras=["front"], lock=True)
    written = _write_front_sequence(scene, plan, tmp_path, generator, sampling={"num_images": 2})
    keep = np.asarray(Image.open(tmp_path / written[1].mask)) == 0
    first, second = ([np.asarray(Image.open(tmp_path / path)) for path in files.images] for files in written)
    assert not np.array_equal(first[0], first[1])  # seeds 3 and 4
    for before, after in zip(first, second, strict=True):
        assert np.array_equal(after[keep], before[keep]) and not np.array_equal(after, before)
    seeds = [read_metadata(tmp_path / path)["options"]["seed"] for path in written[1].images]
    assert seeds == [3, 4]


def test_a_locked_step_records_its_lock_and_reproduces_identically(scene, tmp_path, tiny_pipeline_args, capsys):
    scene_file = _scene_file(scene, tmp_path)
    script = tmp_path / "moves.sqe"
    script.write_text("render original\nmove plant by 0.5 0 0\nrender moved\nrender again\n")
    out = tmp_path / "edit"
    assert main(["edit", str(scene_file), str(script), "-o", str(out), "--lock", *FAST, *tiny_pipeline_args]) == 0
    lock = read_metadata(out / "02_moved.png")["edit"]["region_lock"]
    assert lock["previous_images"] == ["01_original.png"] and lock["mask"] == "02_moved_mask.png"
    parameters = Image.open(out / "02_moved.png").info["parameters"]
    share = f"{100 * lock['regenerated_fraction']:.1f}%"
    margin = f"Margin: {lock['margin_px']:g}"
    expected = f"Mode: locked, Regenerated: {share}, {margin}, Previous: 01_original.png, Mask: 02_moved_mask.png"
    assert f'Region lock: "{expected}"' in parameters
    assert 'Region lock: "Mode: unchanged' in Image.open(out / "03_again.png").info["parameters"]
    assert "Region lock" not in Image.open(out / "01_original.png").info["parameters"]
    capsys.readouterr()

    again = tmp_path / "again"
    for name, note in (("02_moved", f"region-locked: {share} redrawn over 01_original.png"), ("03_again", "02_moved")):
        argv = ["reproduce", str(out / f"{name}.png"), "-o", str(again), "--quiet", *tiny_pipeline_args]
        assert main(argv) == 0
        line = capsys.readouterr().out
        assert "(identical pixels; " in line and note in line, line
        assert np.array_equal(
            np.asarray(Image.open(again / f"{name}.png")), np.asarray(Image.open(out / f"{name}.png"))
        )
    (out / "01_original.png").rename(tmp_path / "elsewhere.png")
    assert main(["reproduce", str(out / "02_moved.png"), "-o", str(tmp_path / "third"), *tiny_pipeline_args]) == 2
    assert "02_moved.png: a region-locked edit step (locked, " in capsys.readouterr().err
