"""Image generation with a tiny random ControlNet + SD pipeline (offline, CPU, 64x64, 2 steps)."""

import json

import numpy as np
import pytest
from PIL import Image

from sq2img import __version__, devices
from sq2img import generation as generate
from sq2img.errors import Sq2imgError
from sq2img.generation import Generator, fingerprints, load_generator, model_family
from sq2img.metadata import read_metadata, save_image
from sq2img.reproduce import reproduce

pytestmark = pytest.mark.usefixtures("single_torch_thread")
FAST = {"steps": 2}


@pytest.fixture(scope="module")
def generator(tiny_pipeline_dir):
    return load_generator(tiny_pipeline_dir / "model", tiny_pipeline_dir / "controlnet", device="cpu", progress=False)


@pytest.fixture(scope="module")
def control():
    """A synthetic depth-like control image: a horizontal ramp with a brighter box."""
    ramp = np.tile(np.linspace(40, 200, 64, dtype=np.float32), (48, 1))
    ramp[10:30, 20:40] = 250
    return np.repeat(ramp[..., None], 3, axis=2).astype(np.uint8)


def pixels(image):
    return np.asarray(image.convert("RGB"))


def test_image_size_follows_control_rounded_to_8(generator, control):
    (image,) = generator.generate(control, "a room", **FAST)
    assert image.size == (64, 48)
    (wider,) = generator.generate(control, "a room", width=80, height=40, **FAST)
    assert wider.size == (80, 40)
    with pytest.raises(Sq2imgError, match="multiples of 8"):
        generator.generate(control, "a room", width=60, height=40, **FAST)


def test_same_seed_same_pixels_other_seed_differs(generator, control):
    first = generator.generate(control, "a room", seed=7, num_images=2, **FAST)
    again = generator.generate(control, "a room", seed=7, **FAST)
    assert np.array_equal(pixels(first[0]), pixels(again[0]))
    assert not np.array_equal(pixels(first[0]), pixels(first[1]))  # image 1 uses seed 8
    seeds = [json.loads(image.info["sq2img"])["options"]["seed"] for image in first]
    assert seeds == [7, 8]
    (eighth,) = generator.generate(control, "a room", seed=8, **FAST)
    assert np.array_equal(pixels(eighth), pixels(first[1]))  # num_images: one call each, the same kernels


def test_style_preset_reaches_the_prompt(generator, control):
    (plain,) = generator.generate(control, "a room", seed=1, **FAST)
    (styled,) = generator.generate(control, "a room", style="cyberpunk", seed=1, **FAST)
    record = json.loads(styled.info["sq2img"])
    assert record["prompt"].startswith("a room, cyberpunk interior at night, neon")
    assert "daylight" in record["negative_prompt"]
    assert record["options"]["style"] == "cyberpunk" and record["options"]["prompt"] == "a room"
    assert styled.info["parameters"].startswith("a room, cyberpunk interior")
    assert not np.array_equal(pixels(plain), pixels(styled))


def test_metadata_round_trips_through_png(generator, control, tmp_path):
    (image,) = generator.generate(control, "a room", "blurry", seed=3, guidance_scale=5.0, controlnet_scale=0.8, **FAST)
    path = save_image(image, tmp_path / "image.png")
    record = read_metadata(path)
    assert record == json.loads(image.info["sq2img"])
    assert record["version"] == __version__
    assert record["model"]["pipeline"] == "StableDiffusionControlNetPipeline"
    assert record["model"]["scheduler"] == "UniPCMultistepScheduler"
    assert record["controlnets"][0]["scale"] == 0.8 and record["controlnets"][0]["condition"] == "depth"
    with Image.open(path) as reopened:
        parameters = reopened.info["parameters"]
        assert np.array_equal(pixels(reopened), pixels(image))
    assert parameters.splitlines()[:2] == ["a room", "Negative prompt: blurry"]
    assert "Steps: 2, Sampler: UniPC, CFG scale: 5, Seed: 3, Size: 64x48" in parameters


def test_reproduce_gives_identical_pixels(generator, control, tmp_path):
    Image.fromarray(control).save(tmp_path / "view_control.png")
    extra = {"control_images": {"depth": "view_control.png"}}
    (image,) = generator.generate(
        tmp_path / "view_control.png", "a room", style="japandi", seed=11, extra_metadata=extra, **FAST
    )
    save_image(image, tmp_path / "view_seed11.png")
    model, controlnet = generator.model, generator.controlnets["depth"]  # folders are recorded by name: pass them
    path, identical = reproduce(tmp_path / "view_seed11.png", tmp_path / "again", model, controlnet, progress=False)
    assert identical and path == tmp_path / "again" / "view_seed11.png"
    assert np.array_equal(pixels(Image.open(path)), pixels(image))
    assert (tmp_path / "again" / "view_control.png").is_file()
    assert read_metadata(path)["options"] == read_metadata(tmp_path / "view_seed11.png")["options"]
    with pytest.raises(Sq2imgError, match="another `out_dir`"):
        reproduce(tmp_path / "view_seed11.png", tmp_path)


def test_shared_generator_is_reused(generator, tiny_pipeline_dir):
    again = load_generator(tiny_pipeline_dir / "model", tiny_pipeline_dir / "controlnet", device="cpu", progress=False)
    assert again is generator


def test_offline_missing_model_names_model_cache_and_fixes():
    with pytest.raises(Sq2imgError) as caught:
        Generator(model="sq2img-tests/no-such-model", device="cpu", offline=True)
    message = str(caught.value)
    assert "'sq2img-tests/no-such-model'" in message and generate.hub_cache_folder() in message
    assert "go online once" in message and "set `model` to a local diffusers folder" in message and "\n" not in message


def test_offline_missing_controlnet_says_controlnet(tiny_pipeline_dir):
    with pytest.raises(Sq2imgError, match=r"controlnet 'sq2img-tests/no-such-controlnet' .*`controlnets\['depth'\]`"):
        Generator(tiny_pipeline_dir / "model", "sq2img-tests/no-such-controlnet", device="cpu", offline=True)


def test_folder_that_is_not_a_pipeline(tmp_path):
    with pytest.raises(Sq2imgError, match="no model_index.json"):
        Generator(model=tmp_path, device="cpu")


def _write_config(folder, name, data):
    path = folder / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))


def test_sdxl_detected_from_the_models_own_config(tmp_path):
    _write_config(
        tmp_path,
        "model_index.json",
        {
            "_class_name": "StableDiffusionXLPipeline",
            "unet": ["diffusers", "UNet2DConditionModel"],
            "text_encoder_2": ["transformers", "CLIPTextModelWithProjection"],
        },
    )
    _write_config(tmp_path, "unet/config.json", {"cross_attention_dim": 2048, "addition_embed_type": "text_time"})
    family, unet = model_family(tmp_path)
    assert family == "sdxl" and unet["cross_attention_dim"] == 2048
    assert generate.default_controlnet(family) == generate.DEFAULT_SDXL_CONTROLNET


def test_sd_family_and_non_sd_pipeline_refused(tiny_pipeline_dir, tmp_path):
    assert model_family(tiny_pipeline_dir / "model")[0] == "sd"
    _write_config(
        tmp_path,
        "model_index.json",
        {"_class_name": "FluxPipeline", "transformer": ["diffusers", "FluxTransformer2DModel"]},
    )
    with pytest.raises(Sq2imgError, match="FluxPipeline"):
        model_family(tmp_path)


def test_controlnet_for_another_base_is_refused(tiny_pipeline_dir, tmp_path):
    _write_config(tmp_path, "config.json", {"_class_name": "ControlNetModel", "cross_attention_dim": 2048})
    with pytest.raises(Sq2imgError, match="does not fit model"):
        Generator(tiny_pipeline_dir / "model", tmp_path, device="cpu")


def test_device_and_dtype_choices():
    assert devices.resolve_dtype("auto", "cpu")[0] == "fp32"
    assert devices.resolve_dtype("auto", "cuda")[0] == "fp16"
    with pytest.raises(Sq2imgError, match="fp16 is not supported on the CPU"):
        devices.resolve_dtype("fp16", "cpu")
    with pytest.raises(Sq2imgError, match="unknown device"):
        devices.resolve_device("tpu")
    assert generate.round_size(500, 333) == (496, 336)


def test_option_checks(generator, control):
    with pytest.raises(Sq2imgError, match="control_start 0.8 and control_end 0.5"):
        generator.generate(control, "a room", control_start=0.8, control_end=0.5, **FAST)
    with pytest.raises(Sq2imgError, match="steps must be a whole number from 1 to 1000"):
        generator.generate(control, "a room", steps=0)


def test_generate_scene_renders_then_generates_like_the_cli(generator, tiny_pipeline_args, tmp_path):
    from pathlib import Path

    from sq2img.cli import main
    from sq2img.render import Renderer
    from sq2img.scene import load_scene

    path = Path(__file__).resolve().parent.parent / "examples" / "living_room.sq.json"
    scene = load_scene(path)
    with Renderer("raycast") as renderer:
        (image,) = generator.generate_scene(
            scene,
            scene.cameras["front"].with_size(64, 64),
            renderer=renderer,
            scene_file=path,
            camera_name="front",
            **FAST,
        )
    record = json.loads(image.info["sq2img"])
    assert image.size == (64, 64) and record["options"]["seed"] == scene.seed and record["prompt"] == scene.prompt
    assert record["camera"]["name"] == "front" and record["scene"]["file"] == path.name
    assert "path" not in record["scene"] and str(path.parent) not in image.info["sq2img"]
    argv = ["render", str(path), "--camera", "front", "--size", "64x64", "--gl", "raycast", "--steps", "2", "--quiet"]
    assert main([*argv, "-o", str(tmp_path), *tiny_pipeline_args]) == 0
    assert np.array_equal(pixels(image), pixels(Image.open(tmp_path / "living_room_front_seed1234.png")))


def test_sdxl_base_gets_the_sdxl_pipeline_and_refuses_an_sd15_controlnet(tiny_pipeline_dir, tmp_path):
    from conftest import build_tiny_sdxl_pipeline

    root = build_tiny_sdxl_pipeline(tmp_path)
    sdxl = Generator(root / "model", root / "controlnet", device="cpu", progress=False)
    assert sdxl.family == "sdxl" and sdxl.info["pipeline"] == "StableDiffusionXLControlNetPipeline"
    assert sdxl.info["scheduler"] == "UniPCMultistepScheduler"
    (image,) = sdxl.generate(np.zeros((64, 64, 3), np.uint8), "a room", seed=2, **FAST)
    assert image.size == (64, 64) and json.loads(image.info["sq2img"])["model"]["family"] == "sdxl"
    with pytest.raises(Sq2imgError, match="does not fit model"):
        Generator(root / "model", tiny_pipeline_dir / "controlnet", device="cpu")


def test_pickle_weights_are_refused(tiny_pipeline_dir, tmp_path):
    from diffusers import ControlNetModel

    ControlNetModel.from_pretrained(tiny_pipeline_dir / "controlnet").save_pretrained(
        tmp_path, safe_serialization=False
    )
    with pytest.raises(Sq2imgError, match="cannot load controlnet .* safetensors diffusers folders only"):
        Generator(tiny_pipeline_dir / "model", tmp_path, device="cpu")


def test_hub_revision_read_from_the_cache_layout(tmp_path):
    repo = tmp_path / "models--org--name"
    (repo / "snapshots" / "0123abcd").mkdir(parents=True)
    (repo / "snapshots" / "0123abcd" / "model_index.json").write_text("{}")
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text("0123abcd")
    assert generate.hub_revision("org/name", "model_index.json", cache_dir=tmp_path) == "0123abcd"
    assert generate.hub_revision("org/other", "model_index.json", cache_dir=tmp_path) is None
    assert generate.hub_revision(tmp_path, "model_index.json") is None


def test_unavailable_device_and_offload_on_cpu_are_clear_errors(tiny_pipeline_dir):
    import torch

    if not torch.cuda.is_available():
        with pytest.raises(Sq2imgError, match="no CUDA GPU is visible"):
            devices.resolve_device("cuda")
    with pytest.raises(Sq2imgError, match="`cpu_offload` .* needs `device` cuda"):
        Generator(tiny_pipeline_dir / "model", tiny_pipeline_dir / "controlnet", device="cpu", cpu_offload=True)


def a1111_fields(line):
    """The fields of an A1111 infotext parameters line, as its parser reads them: ``Key: value`` items
    separated by commas, a value JSON-quoted when it holds commas (then one string)."""
    import re

    pattern = re.compile(r'\s*(\w[\w \-/]+):\s*("(?:\\.|[^\\"])+"|[^,]*)(?:,|$)')
    return {key: json.loads(value) if value.startswith('"') else value for key, value in pattern.findall(line)}


def test_infotext_fields_parse_as_a1111_and_its_controlnet_extension_read_them(generator, control, tmp_path):
    (image,) = generator.generate(control, "a room", seed=3, **FAST)
    fields = a1111_fields(image.info["parameters"].splitlines()[-1])
    assert fields["Steps"] == "2" and fields["Seed"] == "3" and fields["Model"] == "model"
    assert "Model hash" not in fields  # a diffusers folder: no checkpoint file A1111 would hash
    unit = dict(item.strip().split(": ") for item in fields["ControlNet 0"].split(","))  # the extension's split
    short = fingerprints.a1111_short_hash(generator.controlnets["depth"] + "/diffusion_pytorch_model.safetensors")
    assert unit == {
        "Module": "none",
        "Model": f"controlnet [{short}]",
        "Weight": "1",
        "Resize Mode": "Crop and Resize",
        "Low Vram": "False",
        "Guidance Start": "0",
        "Guidance End": "1",
        "Pixel Perfect": "False",
        "Control Mode": "Balanced",
    }
    record = json.loads(image.info["sq2img"])
    record["model"] = {**record["model"], "model": "/models/my, model.safetensors", "model_hash": "0123456789"}
    fields = a1111_fields(generate.generator.attach_metadata(image, record).info["parameters"].splitlines()[-1])
    assert fields["Model hash"] == "0123456789" and fields["Model"] == "my, model"  # its name, quoted as A1111


def test_a1111_model_hashes(tmp_path):
    import hashlib

    data = np.random.RandomState(0).bytes(0x100000 + 0x20000)
    (tmp_path / "model.safetensors").write_bytes(data)
    checkpoint = tmp_path / "model.safetensors"
    assert fingerprints.a1111_model_hash(checkpoint) == hashlib.sha256(data).hexdigest()[:10]  # A1111's Model hash
    assert fingerprints.model_hash(checkpoint) == fingerprints.a1111_model_hash(checkpoint)
    old = hashlib.sha256(data[0x100000 : 0x100000 + 0x10000]).hexdigest()[:8]  # the extension's name [hash]
    assert fingerprints.a1111_short_hash(checkpoint) == old and fingerprints.controlnet_hash(checkpoint) == old
    folder = tmp_path / "controlnet"
    folder.mkdir()
    (folder / "diffusion_pytorch_model.safetensors").write_bytes(data)
    assert fingerprints.controlnet_hash(folder) == old and fingerprints.model_hash(folder) is None
    assert fingerprints.model_hash("some/hub-id") is None and fingerprints.controlnet_hash("some/not-cached") is None
