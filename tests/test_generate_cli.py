"""`sq2img render`, `styles` and `reproduce` end to end: real CLI, ray-cast depth, tiny pipeline."""

import hashlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sq2img import generation as generate
from sq2img.cli import main
from sq2img.metadata import read_metadata
from sq2img.scene import load_scene, save_scene

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "examples" / "living_room.sq.json"
pytestmark = pytest.mark.usefixtures("single_torch_thread")
TINY = ["--gl", "raycast", "--size", "64x64", "--steps", "2", "--quiet"]


@pytest.fixture
def render(tiny_pipeline_args, tmp_path):
    """Run ``sq2img render`` on the living room into ``tmp_path / out``; returns (status, out folder)."""

    def run(*extra, out="out", scene=SCENE, model=tuple(tiny_pipeline_args)):
        folder = tmp_path / out
        return main(["render", str(scene), "-o", str(folder), *TINY, *model, *extra]), folder

    return run


def pixels(path):
    with Image.open(path) as image:
        return np.asarray(image.convert("RGB"))


def test_an_image_per_camera_with_control_and_metadata(render):
    status, out = render("--camera", "front", "--camera", "corner")
    assert status == 0
    for camera in ("front", "corner"):
        image = out / f"living_room_{camera}_seed1234.png"  # the scene's seed
        assert Image.open(image).size == (64, 64)
        record = read_metadata(image)
        control = out / record["control_images"]["depth"]
        assert control.is_file() and Image.open(control).size == (64, 64)
        assert record["camera"]["name"] == camera and record["camera"]["width"] == 64
        assert record["scene"]["sha256"] == hashlib.sha256(SCENE.read_bytes()).hexdigest()
        assert record["prompt"] == load_scene(SCENE).prompt
        assert record["options"]["seed"] == 1234 and record["render"]["backend"] == "raycast"
    assert not np.array_equal(
        pixels(out / "living_room_front_seed1234.png"), pixels(out / "living_room_corner_seed1234.png")
    )


def test_same_seed_same_pixels_other_seed_differs(render):
    render("--camera", "front", "--seed", "5", out="a")
    render("--camera", "front", "--seed", "5", out="b")
    _, out = render("--camera", "front", "--seed", "6", out="c")
    same = [pixels(Path(out.parent / name / "living_room_front_seed5.png")) for name in ("a", "b")]
    assert np.array_equal(*same)
    assert not np.array_equal(same[0], pixels(out / "living_room_front_seed6.png"))


def test_pipeline_is_loaded_once_across_cameras_and_images(render, monkeypatch):
    from diffusers import StableDiffusionControlNetPipeline

    loads = []
    original = StableDiffusionControlNetPipeline.from_pretrained.__func__

    def counting(cls, *args, **kwargs):
        loads.append(args[0])
        return original(cls, *args, **kwargs)

    generate.clear_generators()
    monkeypatch.setattr(StableDiffusionControlNetPipeline, "from_pretrained", classmethod(counting))
    status, out = render("--all-cameras", "--num-images", "2")
    assert status == 0 and len(loads) == 1
    assert len(list(out.glob("*_seed123[45].png"))) == 2 * len(load_scene(SCENE).cameras)
    render("--camera", "top", out="again")  # same process, same model: reused
    assert len(loads) == 1


def test_reproduce_regenerates_identical_pixels(render, capsys):
    _, out = render("--camera", "front", "--style", "rustic", "--seed", "9", "--record-paths")
    status = main(["reproduce", str(out / "living_room_front_seed9.png"), "-o", str(out.parent / "again"), "--quiet"])
    assert status == 0 and "identical pixels" in capsys.readouterr().out
    again = out.parent / "again" / "living_room_front_seed9.png"
    assert np.array_equal(pixels(again), pixels(out / "living_room_front_seed9.png"))
    assert read_metadata(again)["options"] == read_metadata(out / "living_room_front_seed9.png")["options"]


def test_reproduce_asks_for_every_unrecorded_model_in_one_run(render, capsys):
    _, out = render("--camera", "front", "--seed", "9")  # local folders recorded by name only
    status = main(["reproduce", str(out / "living_room_front_seed9.png"), "-o", str(out.parent / "again"), "-q"])
    lines = capsys.readouterr().err.splitlines()
    assert status == 2 and len(lines) == 2 and not (out.parent / "again").exists()
    assert "set --model to it" in lines[0] and "set --controlnet to it" in lines[1]


def test_reproduce_finds_the_models_the_environment_names(render, tiny_pipeline_dir, monkeypatch, capsys):
    """A local model recorded by name is $SQ2IMG_MODEL's / $SQ2IMG_CONTROLNET's when its config is the recorded one."""
    _, out = render("--camera", "front", "--seed", "9")
    image = str(out / "living_room_front_seed9.png")
    monkeypatch.setenv("SQ2IMG_MODEL", str(tiny_pipeline_dir / "model"))
    monkeypatch.setenv("SQ2IMG_CONTROLNET", str(tiny_pipeline_dir / "controlnet"))
    assert main(["reproduce", image, "-o", str(out.parent / "again"), "-q"]) == 0
    assert "identical pixels" in capsys.readouterr().out
    monkeypatch.delenv("SQ2IMG_CONTROLNET")
    assert main(["reproduce", image, "-o", str(out.parent / "third"), "-q"]) == 2
    (line,) = capsys.readouterr().err.splitlines()  # the model is found; the ControlNet is asked for
    assert "set --controlnet to it" in line


def test_style_preset_text_reaches_the_prompt(render):
    _, out = render("--camera", "front", "--prompt", "a lounge", "--style", "industrial")
    record = read_metadata(out / "living_room_front_seed1234.png")
    assert record["prompt"].startswith("a lounge, industrial loft interior, exposed brick walls")
    assert record["options"]["style"] == "industrial"
    assert Image.open(out / "living_room_front_seed1234.png").info["parameters"].startswith("a lounge, industrial loft")


def test_unknown_style_is_a_one_line_error(render, capsys):
    status, out = render("--style", "industrail")
    assert status == 2 and not out.exists()
    assert "did you mean 'industrial'" in capsys.readouterr().err


def test_offline_missing_model_exits_2_before_writing_anything(render, capsys):
    status, out = render("--camera", "front", "--offline", model=("--model", "sq2img-tests/not-downloaded"))
    error = capsys.readouterr().err
    assert status == 2
    assert error.count("\n") == 1 and error.startswith("sq2img: error: model 'sq2img-tests/not-downloaded'")
    assert generate.hub_cache_folder() in error and "go online once" in error and "set --model to a local" in error
    assert not out.exists()  # checked before the control images: `sq2img depth` writes those without weights


def test_every_model_problem_in_one_run(render, tiny_pipeline_dir, capsys):
    missing = ("--model", "./no-model", "--controlnet", "sq2img-tests/no-controlnet", "--lora", "sq2img-tests/no-lora")
    status, out = render("--offline", "--steps", "0", model=missing)
    lines = capsys.readouterr().err.splitlines()
    assert status == 2 and not out.exists()
    for words in ("--steps", "no such file or folder: ./no-model", "'sq2img-tests/no-controlnet'", "no-lora"):
        assert sum(words in line for line in lines) == 1, (words, lines)
    assert all(line.startswith("sq2img: error: ") for line in lines) and len(lines) == 4


def test_camera_size_is_rounded_to_a_multiple_of_8(tiny_pipeline_args, tmp_path):
    scene = load_scene(SCENE)
    camera = scene.cameras["front"]
    save_scene(scene.replace(cameras={"odd": camera.with_size(100, 70)}), tmp_path / "odd.sq.json")
    argv = ["render", str(tmp_path / "odd.sq.json"), "-o", str(tmp_path / "out"), "--gl", "raycast", "--steps", "1"]
    assert main([*argv, "--quiet", *tiny_pipeline_args]) == 0
    assert Image.open(tmp_path / "out" / "odd_odd_seed1234.png").size == (96, 72)


def test_bad_size_is_refused(render, capsys):
    status, _ = render("--camera", "front", "--size", "60x60")
    assert status == 2 and "multiples of 8" in capsys.readouterr().err


def test_styles_lists_and_shows_presets(capsys):
    assert main(["styles"]) == 0
    listing = capsys.readouterr().out
    for name in ("modern", "pink", "scandinavian", "industrial", "japandi", "rustic", "cyberpunk", "watercolor"):
        assert f"\n{name} " in "\n" + listing
    assert main(["styles", "japandi"]) == 0
    assert "{prompt}, japandi interior" in capsys.readouterr().out


def test_reproduce_with_a_model_override(render, tiny_pipeline_dir, tmp_path):
    import shutil

    _, out = render("--camera", "front")
    copy = shutil.copytree(tiny_pipeline_dir / "model", tmp_path / "model_copy")
    argv = ["reproduce", str(out / "living_room_front_seed1234.png"), "-o", str(tmp_path / "again"), "--quiet"]
    controlnet = ["--controlnet", str(tiny_pipeline_dir / "controlnet")]
    assert main([*argv, "--model", str(copy), *controlnet]) == 0
    again = tmp_path / "again" / "living_room_front_seed1234.png"
    assert np.array_equal(pixels(again), pixels(out / "living_room_front_seed1234.png"))
    assert read_metadata(again)["model"]["model"] == "model_copy"  # a folder's name, not its path


def test_no_prompt_anywhere_is_an_error_before_rendering(render, tmp_path, capsys):
    save_scene(load_scene(SCENE).replace(prompt=None), tmp_path / "mute.sq.json")
    status, out = render(scene=tmp_path / "mute.sq.json")
    assert status == 2 and not out.exists()
    assert 'no prompt: pass --prompt "..."' in capsys.readouterr().err


def test_reproduce_rerenders_a_missing_control_image_from_the_unchanged_scene(render, tmp_path, tiny_pipeline_args):
    import shutil

    scene = shutil.copy(SCENE, tmp_path / "room.sq.json")
    _, out = render("--camera", "front", scene=scene)
    (out / "room_front_control.png").unlink()
    argv = ["reproduce", str(out / "room_front_seed1234.png"), "--quiet", "--scene", str(scene), *tiny_pipeline_args]
    assert main([*argv, "-o", str(tmp_path / "again")]) == 0
    assert np.array_equal(
        pixels(tmp_path / "again" / "room_front_seed1234.png"), pixels(out / "room_front_seed1234.png")
    )
    assert (tmp_path / "again" / "room_front_control.png").is_file()
    Path(scene).write_text(Path(scene).read_text().replace('"seed": 1234', '"seed": 4321'))
    assert main([*argv, "-o", str(tmp_path / "third")]) == 2
