"""ControlNet img2img (`--init-image`, `--strength`): library, real CLI, reproduce and batch on the tiny pipeline."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sq2img.batch import read_jobs
from sq2img.cli import main
from sq2img.errors import Sq2imgError
from sq2img.generation import InitImage, load_generator
from sq2img.metadata import read_metadata
from sq2img.views import LATER_FIELDS, Job, job_init_image, plan

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "examples" / "living_room.sq.json"
pytestmark = pytest.mark.usefixtures("single_torch_thread")
TINY = ["--gl", "raycast", "--size", "64x64", "--steps", "4", "--quiet", "--camera", "front"]


def pixels(path_or_image):
    image = Image.open(path_or_image) if isinstance(path_or_image, (str, Path)) else path_or_image
    return np.asarray(image.convert("RGB"))


def noise_image(path, size=(80, 48), seed=1):
    Image.fromarray(np.random.RandomState(seed).randint(0, 255, (size[1], size[0], 3)).astype(np.uint8)).save(path)
    return path


@pytest.fixture(scope="module")
def generator(tiny_pipeline_dir):
    return load_generator(tiny_pipeline_dir / "model", tiny_pipeline_dir / "controlnet", "cpu", progress=False)


def test_img2img_is_diffusers_pipeline_on_the_same_components(generator, tmp_path):
    import torch
    from diffusers import StableDiffusionControlNetImg2ImgPipeline

    control = np.random.RandomState(0).randint(0, 255, (64, 64, 3)).astype(np.uint8)
    init = Image.open(noise_image(tmp_path / "init.png", (64, 64)))
    (image,) = generator.generate(control, "a room", seed=3, steps=4, init_image=init, strength=0.5)
    pipeline = generator.img2img_pipeline
    assert isinstance(pipeline, StableDiffusionControlNetImg2ImgPipeline)
    assert pipeline.unet is generator.pipeline.unet and pipeline.controlnet is generator.pipeline.controlnet
    bare = pipeline(
        "a room",
        image=init,
        control_image=Image.fromarray(control),
        strength=0.5,
        controlnet_conditioning_scale=1.0,  # the img2img pipeline's default is 0.8
        num_inference_steps=4,
        width=64,
        height=64,
        generator=torch.Generator("cpu").manual_seed(3),
    ).images[0]
    assert np.array_equal(pixels(image), pixels(bare))
    record = json.loads(image.info["sq2img"])
    assert record["model"]["pipeline"] == "StableDiffusionControlNetImg2ImgPipeline"
    assert record["options"]["strength"] == 0.5 and record["init_image"]["file"] is None
    (other,) = generator.generate(control, "a room", seed=3, steps=4, init_image=init.rotate(90), strength=0.5)
    (text,) = generator.generate(control, "a room", seed=3, steps=4)
    assert not np.array_equal(pixels(image), pixels(other))  # the init image matters
    assert not np.array_equal(pixels(image), pixels(text))
    assert "strength" not in json.loads(text.info["sq2img"])["options"]


def test_bad_init_options_are_refused(generator, tmp_path):
    control = np.zeros((64, 64, 3), np.uint8)
    init = noise_image(tmp_path / "init.png")
    with pytest.raises(Sq2imgError, match="`strength` needs an `init_image`"):
        generator.generate(control, "a room", steps=2, strength=0.5)
    with pytest.raises(Sq2imgError, match="leaves no denoising step"):
        generator.generate(control, "a room", steps=2, init_image=init, strength=0.2)
    with pytest.raises(Sq2imgError, match="strength` must be a finite number from 0 to 1"):
        generator.generate(control, "a room", steps=2, init_image=init, strength=1.5)
    (tmp_path / "broken.png").write_bytes(b"\x89PNG not really")
    with pytest.raises(Sq2imgError, match="broken.png: cannot read init image"):
        InitImage.from_file(tmp_path / "broken.png")


@pytest.fixture
def render(tiny_pipeline_args, tmp_path):
    def run(*extra, out="out"):
        folder = tmp_path / out
        return main(["render", str(SCENE), "-o", str(folder), *TINY, *tiny_pipeline_args, *extra]), folder

    return run


def test_cli_img2img_records_the_init_image_and_reproduces_identically(render, tmp_path, tiny_pipeline_args, capsys):
    init = noise_image(tmp_path / "photo.png")  # 80x48: resized to 64x64
    status, out = render("--init-image", str(init), "--strength", "0.5", "--record-paths")
    assert status == 0
    assert "sq2img: warning: init image photo.png is 80x48; resized to the output size 64x64" in capsys.readouterr().err
    image = out / "living_room_front_seed1234.png"
    record = read_metadata(image)
    assert record["init_image"]["file"] == "photo.png" and record["init_image"]["size"] == [80, 48]
    assert record["init_image"]["sha256"] == hashlib.sha256(init.read_bytes()).hexdigest()
    assert record["options"]["strength"] == 0.5
    assert "Denoising strength: 0.5" in Image.open(image).info["parameters"]
    _, plain = render(out="plain")
    assert not np.array_equal(pixels(image), pixels(plain / "living_room_front_seed1234.png"))

    again = ["reproduce", str(image), "--quiet"]
    missing = "made from the init image photo.png (img2img), which is not beside it (missing, unreadable or other"
    assert main([*again, "-o", str(tmp_path / "a")]) == 2  # a recorded path is never opened (issue 29, case 3)
    assert missing in capsys.readouterr().err
    init.rename(tmp_path / "moved.png")
    assert main([*again, "-o", str(tmp_path / "b"), "--init-image", str(tmp_path / "moved.png")]) == 0
    assert np.array_equal(pixels(tmp_path / "b" / image.name), pixels(image))
    assert (tmp_path / "b" / "photo.png").read_bytes() == (tmp_path / "moved.png").read_bytes()  # copied beside
    noise_image(out / "photo.png", seed=2)  # beside the image, under its name, but other pixels
    assert main([*again, "-o", str(tmp_path / "c")]) == 2
    assert missing in capsys.readouterr().err
    argv = [*again, "-o", str(tmp_path / "c"), "--init-image", str(out / "photo.png")]
    assert main(argv) == 2 and "pixels differ from the init image" in capsys.readouterr().err
    (out / "photo.png").write_bytes((tmp_path / "moved.png").read_bytes())  # the right one beside it: found
    assert main([*again, "-o", str(tmp_path / "d")]) == 0
    assert np.array_equal(pixels(tmp_path / "d" / image.name), pixels(image))


def test_cli_restyles_a_previous_result_found_beside_it(render, tmp_path, tiny_pipeline_args, capsys):
    _, out = render("--seed", "5")
    previous = out / "living_room_front_seed5.png"
    assert render("--seed", "6", "--init-image", str(previous), "--style", "rustic")[0] == 0
    restyled = out / "living_room_front_seed6.png"
    assert read_metadata(restyled)["init_image"]["file"] == previous.name
    capsys.readouterr()
    argv = ["reproduce", str(restyled), "-o", str(tmp_path / "again"), "--quiet", *tiny_pipeline_args]
    assert main(argv) == 0 and "identical pixels" in capsys.readouterr().out  # no resize: no warning either
    assert np.array_equal(pixels(tmp_path / "again" / restyled.name), pixels(restyled))


def test_cli_bad_init_image_fails_before_anything_is_written(render, tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("not an image")
    for extra, message in (
        (["--init-image", str(tmp_path / "missing.png")], "missing.png: no such file"),
        (["--init-image", str(tmp_path / "notes.txt")], "notes.txt: cannot read init image"),
        (["--strength", "0.5"], "--strength needs --init-image"),
        (["--init-image", str(noise_image(tmp_path / "i.png")), "--strength", "0.1"], "--strength 0.1 of 4 steps"),
        (["--init-image", str(tmp_path / "i.png"), "--strength", "2"], "--strength must be a finite number from 0"),
    ):
        status, out = render(*extra, out="never")
        error = capsys.readouterr().err
        assert status == 2 and message in error and error.count("\n") == 1, error
        assert not out.exists()


def test_batch_job_with_an_init_image(tiny_pipeline_dir, tmp_path, capsys):
    init = noise_image(tmp_path / "photo.png", (64, 64))
    jobs = plan(SCENE, cameras=["front"], prompts=["a"], size="64x64", steps=4)
    with_init = plan(SCENE, cameras=["front"], prompts=["a"], size="64x64", steps=4, init_image=init, strength=0.5)
    assert with_init[0].init_image_sha256 and with_init[0].hash != jobs[0].hash
    later = ("scene", "init_image", "sampler", *LATER_FIELDS)  # fields added later: left out while unset
    legacy = {k: v for k, v in jobs[0].to_dict().items() if k not in later}
    canonical = json.dumps(legacy, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    assert jobs[0].hash == hashlib.sha256(canonical.encode()).hexdigest()  # unchanged by the new fields
    with pytest.raises(Sq2imgError, match="`strength` needs an `init_image`"):
        Job.from_dict({**jobs[0].to_dict(), "strength": 0.5})

    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        f'scenes = ["{SCENE}"]\ncameras = ["front"]\nprompts = ["a room"]\nsize = "64x64"\nsteps = 4\n'
        f'model = "{tiny_pipeline_dir / "model"}"\ncontrolnets = {{ depth = "{tiny_pipeline_dir / "controlnet"}" }}\n'
        'init_image = "photo.png"\nstrength = 0.5\n'
    )
    out = tmp_path / "data"
    assert main(["batch", str(sweep), "-o", str(out), "--gl", "raycast", "--quiet", "--threads", "1"]) == 0
    (image,) = (out / "images").glob("*.png")
    assert read_metadata(image)["init_image"]["file"] == "photo.png"
    (planned,) = [job for _, job in read_jobs(sweep)]
    noise_image(init, (64, 64), seed=8)  # changed after planning: the job refuses it
    with pytest.raises(Sq2imgError, match="the init image changed since the job was planned"):
        job_init_image(planned)


def test_edit_starts_full_steps_from_the_init_image(tmp_path, tiny_pipeline_args, capsys):
    init = noise_image(tmp_path / "photo.png", (64, 64))
    script = tmp_path / "moves.sqe"
    script.write_text('render first\nprompt "a lounge"\nrender second\n')
    out = tmp_path / "edit"
    argv = ["edit", str(SCENE), str(script), "-o", str(out), *TINY, *tiny_pipeline_args, "--init-image", str(init)]
    assert main(argv) == 0
    for name in ("01_first", "02_second"):
        record = read_metadata(out / f"{name}.png")
        assert record["init_image"]["file"] == "photo.png" and record["options"]["strength"] == 0.75
    capsys.readouterr()
    again = ["reproduce", str(out / "02_second.png"), "-o", str(tmp_path / "again"), "--quiet", *tiny_pipeline_args]
    assert main([*again, "--init-image", str(init)]) == 0 and "identical pixels" in capsys.readouterr().out
    assert main([*argv[:5], "--depth-only", "--init-image", str(init)]) == 2
    assert "--init-image and --strength are for generated images" in capsys.readouterr().err


def test_sdxl_img2img_uses_the_sdxl_pipeline_and_repeats(tmp_path):
    from conftest import build_tiny_sdxl_pipeline

    root = build_tiny_sdxl_pipeline(tmp_path / "xl")
    generator = load_generator(root / "model", root / "controlnet", "cpu", progress=False)
    control = np.random.RandomState(0).randint(0, 255, (64, 64, 3)).astype(np.uint8)
    init = noise_image(tmp_path / "init.png", (64, 64))
    images = [generator.generate(control, "a room", seed=3, steps=4, init_image=init, strength=0.5)[0] for _ in "ab"]
    assert np.array_equal(*map(pixels, images))
    assert json.loads(images[0].info["sq2img"])["model"]["pipeline"] == "StableDiffusionXLControlNetImg2ImgPipeline"
