"""Several ControlNets at once: two tiny random ControlNets (depth + seg) through the library and the real CLI."""

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sq2img.cli import main
from sq2img.generation import Generator, load_generator
from sq2img.generation.fingerprints import WEIGHTS_NAMES, a1111_short_hash
from sq2img.metadata import read_metadata

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "examples" / "living_room.sq.json"
TINY = ["--gl", "raycast", "--size", "64x64", "--steps", "2", "--quiet", "--camera", "front"]
pytestmark = pytest.mark.usefixtures("single_torch_thread")


@pytest.fixture(scope="module")
def two_units(tiny_pipeline_dir):
    return {"depth": tiny_pipeline_dir / "controlnet", "seg": tiny_pipeline_dir / "controlnet_seg"}


def pixels(image):
    with Image.open(image) if isinstance(image, (str, Path)) else image as opened:
        return np.asarray(opened.convert("RGB"))


def _controls():
    depth = np.tile(np.linspace(40, 220, 64, dtype=np.uint8), (64, 1))
    seg = np.zeros((64, 64, 3), np.uint8)
    seg[16:48, 8:40] = (204, 5, 255)
    return {"depth": np.repeat(depth[..., None], 3, axis=2), "seg": seg}


def test_two_units_equal_a_bare_diffusers_multi_controlnet_call(tiny_pipeline_dir, two_units):
    import torch
    from diffusers import MultiControlNetModel

    generator = load_generator(tiny_pipeline_dir / "model", two_units, device="cpu", progress=False)
    assert isinstance(generator.pipeline.controlnet, MultiControlNetModel) and generator.conditions == ("depth", "seg")
    controls = _controls()
    (image,) = generator.generate(controls, "a room", seed=4, steps=2, controlnet_scale={"depth": 1.0, "seg": 0.6})
    bare = generator.pipeline(
        prompt="a room",
        image=[Image.fromarray(controls["depth"]), Image.fromarray(controls["seg"])],
        controlnet_conditioning_scale=[1.0, 0.6],
        num_inference_steps=2,
        generator=torch.Generator("cpu").manual_seed(4),
        width=64,
        height=64,
    ).images[0]
    assert np.array_equal(pixels(image), pixels(bare))
    (seg_off,) = generator.generate(controls, "a room", seed=4, steps=2, controlnet_scale=[1.0, 0.0])
    assert not np.array_equal(pixels(seg_off), pixels(image))  # the second ControlNet acts
    record = json.loads(image.info["sq2img"])
    assert [(u["condition"], u["scale"], u["start"], u["end"]) for u in record["controlnets"]] == [
        ("depth", 1.0, 0.0, 1.0),
        ("seg", 0.6, 0.0, 1.0),
    ]
    assert record["controlnets"][1]["model"] == "controlnet_seg"  # a folder: its name and config hash only
    assert len(record["controlnets"][1]["config_sha256"]) == 64


def test_one_image_for_two_units_and_a_missing_scale_are_refused(tiny_pipeline_dir, two_units):
    from sq2img.errors import Sq2imgError

    generator = load_generator(tiny_pipeline_dir / "model", two_units, device="cpu", progress=False)
    with pytest.raises(Sq2imgError, match=r"`control_image` is one value for 2 ControlNets \(depth, seg\)"):
        generator.generate(_controls()["depth"], "a room", steps=1)
    with pytest.raises(Sq2imgError, match="`controlnet_scale` has nothing for 'seg'"):
        generator.generate(_controls(), "a room", steps=1, controlnet_scale={"depth": 1.0})
    with pytest.raises(Sq2imgError, match=r"controlnet_scale\['seg'\] must be a finite number from 0 to 10, got -1"):
        generator.generate(_controls(), "a room", steps=1, controlnet_scale={"depth": 1.0, "seg": -1.0})


@pytest.fixture
def render(tiny_pipeline_dir, tmp_path):
    def run(*extra, out="out", scene=SCENE):
        folder = tmp_path / out
        argv = ["render", str(scene), "-o", str(folder), *TINY, "--model", str(tiny_pipeline_dir / "model")]
        return main([*argv, "--controlnet", str(tiny_pipeline_dir / "controlnet"), *extra]), folder

    return run


def test_cli_two_controlnets_record_a1111_units_and_reproduce_identically(render, tiny_pipeline_dir, capsys):
    seg = str(tiny_pipeline_dir / "controlnet_seg")
    status, out = render("--condition", "depth", "--condition", f"seg={seg}:0.6", "--seed", "3")
    assert status == 0
    image = out / "living_room_front_seed3.png"
    record = read_metadata(image)
    assert record["control_images"] == {"depth": "living_room_front_control.png", "seg": "living_room_front_seg.png"}
    assert Image.open(out / "living_room_front_seg.png").size == (64, 64)
    parameters = Image.open(image).info["parameters"]
    # the ControlNet extension's unit form: no preprocessor (sq2img renders the control image), its model
    # named by folder and the extension's short hash of the weights file
    names = ("controlnet", "controlnet_seg")
    short = {name: a1111_short_hash(tiny_pipeline_dir / name / WEIGHTS_NAMES[0]) for name in names}
    rest = "Resize Mode: Crop and Resize, Low Vram: False, Guidance Start: 0, Guidance End: 1, Pixel Perfect: False"
    for index, (name, weight) in enumerate((("controlnet", 1), ("controlnet_seg", 0.6))):
        unit = f'ControlNet {index}: "Module: none, Model: {name} [{short[name]}], Weight: {weight}, {rest}'
        assert unit + ', Control Mode: Balanced"' in parameters
    assert [unit["model_hash"] for unit in record["controlnets"]] == list(short.values())
    _, depth_only = render("--seed", "3", out="depth_only")
    assert not np.array_equal(pixels(image), pixels(depth_only / "living_room_front_seed3.png"))

    again = out.parent / "again"
    models = ["--model", str(tiny_pipeline_dir / "model"), "--controlnet", str(tiny_pipeline_dir / "controlnet")]
    models += ["--controlnet-seg", seg]  # local folders are recorded by name: pass them
    assert main(["reproduce", str(image), "-o", str(again), "--quiet", *models]) == 0
    assert "identical pixels" in capsys.readouterr().out
    assert np.array_equal(pixels(again / image.name), pixels(image))
    assert read_metadata(again / image.name)["controlnets"] == record["controlnets"]
    assert (again / "living_room_front_seg.png").is_file()


def test_cli_reproduce_rerenders_a_missing_seg_image(render, tiny_pipeline_dir, tmp_path):
    import shutil

    scene = shutil.copy(SCENE, tmp_path / "room.sq.json")
    seg = str(tiny_pipeline_dir / "controlnet_seg")
    _, out = render("--condition", "depth", "--condition", f"seg={seg}:0.5", scene=scene)
    (out / "room_front_seg.png").unlink()
    argv = ["reproduce", str(out / "room_front_seed1234.png"), "-o", str(tmp_path / "again"), "--quiet"]
    argv += ["--scene", str(scene), "--model", str(tiny_pipeline_dir / "model"), "--controlnet-seg", seg]
    assert main([*argv, "--controlnet", str(tiny_pipeline_dir / "controlnet")]) == 0
    again = tmp_path / "again" / "room_front_seed1234.png"
    assert np.array_equal(pixels(again), pixels(out / "room_front_seed1234.png"))


@pytest.mark.parametrize(
    ("condition", "message"),
    [
        ("sgg", "--condition sgg: unknown condition 'sgg' (did you mean 'seg'?)"),
        ("seg:-0.5", "--condition seg:-0.5: the scale must be >= 0, got -0.5"),
        ("seg=", "--condition seg=: no ControlNet after '='"),
        ("seg:50", "--condition seg:SCALE must be a finite number from 0 to 10, got 50"),
    ],
)
def test_bad_conditions_are_one_line_errors_before_anything_is_written(render, capsys, condition, message):
    status, out = render("--condition", "depth", "--condition", condition)
    error = capsys.readouterr().err
    assert status == 2 and not out.exists()
    assert error.startswith(f"sq2img: error: {message}")  # then any other problem of the run, a line each
    assert all(line.startswith("sq2img: error: ") for line in error.splitlines())


def test_a_controlnet_for_another_base_is_refused_before_anything_is_written(render, tmp_path, capsys):
    folder = tmp_path / "xl_seg"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"_class_name": "ControlNetModel", "cross_attention_dim": 2048}))
    status, out = render("--condition", "depth", "--condition", "seg", "--controlnet-seg", str(folder))
    error = capsys.readouterr().err
    assert status == 2 and not out.exists() and error.count("\n") == 1
    assert "seg controlnet" in error and "does not fit model" in error
    assert "set --controlnet-seg to a ControlNet made for that base" in error


def test_sdxl_without_a_default_for_a_condition_names_the_option(tmp_path, capsys):
    from conftest import build_tiny_sdxl_pipeline

    root = build_tiny_sdxl_pipeline(tmp_path / "xl")
    argv = ["render", str(SCENE), "-o", str(tmp_path / "out"), *TINY, "--model", str(root / "model")]
    status = main([*argv, "--controlnet", str(root / "controlnet"), "--condition", "depth", "--condition", "seg"])
    error = capsys.readouterr().err
    assert status == 2 and not (tmp_path / "out").exists()
    assert "no default SDXL ControlNet for the 'seg' condition" in error and "set --controlnet-seg to" in error
    generator = Generator(root / "model", {"depth": root / "controlnet", "seg": root / "controlnet"}, device="cpu")
    (image,) = generator.generate(_controls(), "a room", seed=1, steps=2, controlnet_scale=[1.0, 0.5])
    assert image.size == (64, 64) and type(generator.pipeline).__name__ == "StableDiffusionXLControlNetPipeline"
    assert len(json.loads(image.info["sq2img"])["controlnets"]) == 2


def test_region_lock_with_two_conditions_keeps_pixels_outside_the_region(tiny_pipeline_dir, tmp_path, capsys):
    from sq2img.scene import load_scene, save_scene

    scene = load_scene(SCENE)
    save_scene(scene, tmp_path / "room.sq.json")
    moved = next(obj.id for obj in scene.objects if obj.label in ("plant", "lamp", "armchair"))
    script = tmp_path / "move.sqe"
    script.write_text(f"render original\nmove {moved} by 0.4 0 0\nrender moved\n")
    out = tmp_path / "edit"
    argv = ["edit", str(tmp_path / "room.sq.json"), str(script), "-o", str(out), *TINY, "--lock"]
    argv += ["--model", str(tiny_pipeline_dir / "model"), "--controlnet", str(tiny_pipeline_dir / "controlnet")]
    argv += ["--condition", "depth", "--condition", f"seg={tiny_pipeline_dir / 'controlnet_seg'}:0.7"]
    assert main(argv) == 0
    assert any(line.startswith("step 2 'moved': locked, ") for line in capsys.readouterr().out.splitlines())
    for step in ("01_original", "02_moved"):
        assert (out / f"{step}_control.png").is_file() and (out / f"{step}_seg.png").is_file()
    mask = np.asarray(Image.open(out / "02_moved_mask.png"))
    keep = mask == 0
    before, after = pixels(out / "01_original.png"), pixels(out / "02_moved.png")
    assert keep.any() and (~keep).any()
    assert np.array_equal(after[keep], before[keep]) and not np.array_equal(after, before)
    record = read_metadata(out / "02_moved.png")
    assert record["model"]["pipeline"] == "StableDiffusionControlNetInpaintPipeline"
    assert [unit["condition"] for unit in record["controlnets"]] == ["depth", "seg"]
    assert record["controlnets"][1]["scale"] == 0.7


def test_three_units_with_a_normal_map(render, tiny_pipeline_dir):
    other = str(tiny_pipeline_dir / "controlnet_seg")  # any ControlNet of this base stands in for the normal one
    status, out = render(
        "--condition",
        "depth",
        "--condition",
        "seg:0.6",
        "--controlnet-seg",
        other,
        "--condition",
        f"normal={other}:0.5",
    )
    assert status == 0
    record = read_metadata(out / "living_room_front_seed1234.png")
    assert [(u["condition"], u["scale"]) for u in record["controlnets"]] == [
        ("depth", 1.0),
        ("seg", 0.6),
        ("normal", 0.5),
    ]
    normal = pixels(out / record["control_images"]["normal"])
    assert record["control_images"]["normal"] == "living_room_front_normal.png"
    assert normal.std() > 10  # a real normal map, not a blank image
