"""How models load: single-file checkpoints, LoRAs, ControlNets saved in the model folder, fp16 variants,
failing fast without a hub. Real CLI and diffusers loaders on the tiny offline pipeline."""

import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sq2img.cli import main
from sq2img.errors import Sq2imgError
from sq2img.generation import checkpoints, fingerprints, hub, models
from sq2img.metadata import read_metadata
from tests.ldm_format import save_ldm_checkpoint, save_ldm_controlnet

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "examples" / "living_room.sq.json"
TINY = ["--gl", "raycast", "--size", "64x64", "--steps", "2", "--quiet", "--camera", "front", "--seed", "3"]
IMAGE = "living_room_front_seed3.png"
pytestmark = pytest.mark.usefixtures("single_torch_thread")


def pixels(path):
    with Image.open(path) as image:
        return np.asarray(image.convert("RGB"))


@pytest.fixture(scope="module")
def files(tiny_pipeline_dir, tmp_path_factory):
    """Single files of the tiny pipeline: ``model.safetensors`` (LDM layout, as community checkpoints ship),
    the ControlNet as one file in diffusers' layout (``depth.safetensors``) and in the original one
    (``control_depth.safetensors``), and two tiny LoRAs made with peft on the tiny UNet."""
    folder = tmp_path_factory.mktemp("single_files")
    save_ldm_checkpoint(tiny_pipeline_dir / "model", folder / "model.safetensors")
    shutil.copy(tiny_pipeline_dir / "controlnet" / "diffusion_pytorch_model.safetensors", folder / "depth.safetensors")
    save_ldm_controlnet(tiny_pipeline_dir / "controlnet", folder / "control_depth.safetensors")  # lllyasviel's layout
    make_lora(tiny_pipeline_dir / "model", folder / "detail", seed=0)
    make_lora(tiny_pipeline_dir / "model", folder / "other", seed=1)
    return folder


def make_lora(model_dir, out, seed):
    """A LoRA (rank 4) on the tiny UNet's attention, random A and B so it changes the image; saved by diffusers."""
    import torch
    from diffusers import StableDiffusionPipeline, UNet2DConditionModel
    from diffusers.utils import convert_state_dict_to_diffusers
    from peft import LoraConfig
    from peft.utils import get_peft_model_state_dict

    torch.manual_seed(seed)
    unet = UNet2DConditionModel.from_pretrained(model_dir / "unet")
    targets = ["to_q", "to_k", "to_v", "to_out.0"]
    unet.add_adapter(LoraConfig(r=4, lora_alpha=4, init_lora_weights=False, target_modules=targets))
    layers = convert_state_dict_to_diffusers(get_peft_model_state_dict(unet))
    StableDiffusionPipeline.save_lora_weights(out, unet_lora_layers=layers, safe_serialization=True)
    return out / "pytorch_lora_weights.safetensors"


@pytest.fixture
def render(tiny_pipeline_dir, tmp_path):
    """``sq2img render`` of the living room's front camera into ``tmp_path / out``: (status, image path)."""

    def run(*extra, out="out"):
        folder = tmp_path / out
        status = main(["render", str(SCENE), "-o", str(folder), *TINY, *extra])
        return status, folder / IMAGE

    return run


@pytest.fixture(scope="module")
def folders_image(tiny_pipeline_dir, tmp_path_factory):
    """The image of the diffusers folders (model/ and controlnet/), the reference for identical pixels."""
    out = tmp_path_factory.mktemp("folders")
    model = ["--model", str(tiny_pipeline_dir / "model"), "--controlnet", str(tiny_pipeline_dir / "controlnet")]
    assert main(["render", str(SCENE), "-o", str(out), *TINY, *model]) == 0
    return pixels(out / IMAGE)


# -- single-file checkpoints ----------------------------------------------------------------------
def test_single_file_checkpoints_load_like_their_folders(render, files, tiny_pipeline_dir, folders_image):
    status, image = render(
        "--model",
        str(files / "model.safetensors"),
        "--model-config",
        str(tiny_pipeline_dir / "model"),
        "--condition",
        f"depth={files / 'depth.safetensors'}",
        "--controlnet-config",
        str(tiny_pipeline_dir / "controlnet"),
    )
    assert status == 0
    assert np.array_equal(pixels(image), folders_image)  # the LDM file converted to the same weights
    record = read_metadata(image)
    assert record["model"]["model"] == "model.safetensors"  # by name, not path
    assert record["model"]["model_sha256"] == checkpoints.file_sha256(files / "model.safetensors")
    assert record["model"]["model_config"] == "model" and record["model"]["model_config_sha256"] is None
    unit = record["controlnets"][0]
    assert unit["model"] == "depth.safetensors" and unit["config"] == "controlnet"
    assert unit["sha256"] == checkpoints.file_sha256(files / "depth.safetensors")
    parameters = Image.open(image).info["parameters"]  # A1111's hashes of the files, its names for them
    assert f"Model hash: {record['model']['model_sha256'][:10]}, Model: model, " in parameters
    short = fingerprints.a1111_short_hash(files / "depth.safetensors")
    assert f'ControlNet 0: "Module: none, Model: depth [{short}], ' in parameters
    config = ["--controlnet-config", str(tiny_pipeline_dir / "controlnet")]
    status, image = render(
        "--model", str(tiny_pipeline_dir / "model"), "--controlnet", str(files / "control_depth.safetensors"), *config,
        out="original_layout",
    )  # fmt: skip
    assert status == 0 and np.array_equal(pixels(image), folders_image)


@pytest.fixture(scope="module")
def tiny_sdxl(tmp_path_factory):
    """A tiny SDXL pipeline whose two text encoders differ in width (as SDXL's do: diffusers' conversion tells
    them apart by it), its ControlNet, and the pipeline as one LDM-layout file ``xl.safetensors``."""
    from tests.conftest import build_tiny_sdxl_pipeline

    root = build_tiny_sdxl_pipeline(tmp_path_factory.mktemp("tiny_sdxl"), second_width=48)
    save_ldm_checkpoint(root / "model", root / "xl.safetensors")
    return root


def test_sdxl_single_file_loads_like_its_folder(tiny_sdxl, tmp_path):
    controlnet = ["--controlnet", str(tiny_sdxl / "controlnet")]
    folder, single = tmp_path / "folder", tmp_path / "single"
    assert main(["render", str(SCENE), "-o", str(folder), *TINY, "--model", str(tiny_sdxl / "model"), *controlnet]) == 0
    model = ["--model", str(tiny_sdxl / "xl.safetensors"), "--model-config", str(tiny_sdxl / "model")]
    assert main(["render", str(SCENE), "-o", str(single), *TINY, *model, *controlnet]) == 0
    assert np.array_equal(pixels(single / IMAGE), pixels(folder / IMAGE))
    record = read_metadata(single / IMAGE)["model"]
    assert record["family"] == "sdxl" and record["pipeline"] == "StableDiffusionXLControlNetPipeline"


def test_reproduce_of_a_single_file_image(render, files, tiny_pipeline_dir, tmp_path, capsys):
    config = ["--model-config", str(tiny_pipeline_dir / "model")]
    status, image = render(
        "--model", str(files / "model.safetensors"), *config, "--controlnet", str(tiny_pipeline_dir / "controlnet"),
        "--record-paths",
    )  # fmt: skip
    assert status == 0
    assert main(["reproduce", str(image), "-o", str(tmp_path / "again"), "--quiet"]) == 0
    assert "identical pixels" in capsys.readouterr().out
    status, image = render(
        "--model", str(files / "model.safetensors"), *config, "--controlnet", str(tiny_pipeline_dir / "controlnet"),
        out="by_name",
    )  # fmt: skip
    again = ["reproduce", str(image), "-o", str(tmp_path / "again2"), "--quiet"]
    again += ["--model", str(files / "model.safetensors"), "--controlnet", str(tiny_pipeline_dir / "controlnet")]
    assert main(again) == 2  # the config folder was recorded by name only: inferred again, not cached here
    assert "--model-config" in capsys.readouterr().err
    assert main([*again, *config]) == 0 and "identical pixels" in capsys.readouterr().out


def test_offline_single_file_without_its_config_names_the_config_and_the_flag(render, files, tmp_path, capsys):
    status, _ = render("--model", str(files / "model.safetensors"))
    error = capsys.readouterr().err.strip()
    assert status == 2 and "\n" not in error
    assert "model.safetensors" in error and "'stable-diffusion-v1-5/stable-diffusion-v1-5'" in error
    assert "--model-config" in error and "downloads are off" in error
    assert not (tmp_path / "out").exists()  # checked before any control image is written


def test_single_file_dispatch_by_the_files_tensors(files, tmp_path):
    import torch
    from safetensors.torch import save_file

    source = models.config_source
    assert source(files / "model.safetensors") == "stable-diffusion-v1-5/stable-diffusion-v1-5"
    assert source(files / "depth.safetensors", role="controlnet") == "lllyasviel/control_v11p_sd15_canny"
    assert source(files / "model.safetensors", "my/config") == "my/config"  # a given config wins
    xl = tmp_path / "xl.safetensors"  # SDXL is told by its second text encoder's tensors
    save_file({checkpoints_key("xl_base"): torch.zeros(1)}, str(xl))
    assert source(xl) == "stabilityai/stable-diffusion-xl-base-1.0"
    with pytest.raises(Sq2imgError, match=r"xl.safetensors: this single-file .* 'stabilityai/stable-diffusion-xl-base"):
        models.model_family(xl, offline=True)
    assert source("some/hub-id") == "some/hub-id" and source(files) == str(files)
    original = tmp_path / "control_sd15_depth.safetensors"  # lllyasviel's own layout
    save_file({"input_hint_block.0.weight": torch.zeros(1), "time_embed.0.weight": torch.zeros(1)}, str(original))
    assert source(original, role="controlnet") == "lllyasviel/control_v11p_sd15_canny"
    with pytest.raises(Sq2imgError, match="is a LoRA, not a model; give it as a LoRA"):
        source(files / "detail" / "pytorch_lora_weights.safetensors")
    unet_only = tmp_path / "unet.safetensors"
    save_file({"conv_in.weight": torch.zeros(1)}, str(unet_only))
    with pytest.raises(Sq2imgError, match="an unrecognised checkpoint, which sq2img does not load"):
        source(unet_only)


def checkpoints_key(kind):
    from diffusers.loaders.single_file_utils import CHECKPOINT_KEY_NAMES

    return CHECKPOINT_KEY_NAMES[kind]


def test_single_files_in_the_wrong_role_pickles_and_junk_are_refused(render, files, tmp_path, capsys):
    status, _ = render("--model", str(files / "depth.safetensors"))
    assert status == 2 and "is a SD 1.x ControlNet checkpoint, not a model" in capsys.readouterr().err
    pickle = tmp_path / "model.ckpt"
    pickle.write_bytes(b"not read")
    status, _ = render("--model", str(pickle))
    assert status == 2 and "pickled checkpoint (.ckpt)" in capsys.readouterr().err
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 64)
    status, _ = render("--model", str(junk))
    assert status == 2 and "not a readable safetensors checkpoint" in capsys.readouterr().err


# -- LoRA ------------------------------------------------------------------------------------------
def test_lora_changes_the_image_is_recorded_and_reproduced(render, files, tiny_pipeline_args, folders_image, tmp_path,
                                                             capsys):  # fmt: skip
    lora = files / "detail" / "pytorch_lora_weights.safetensors"
    status, image = render(*tiny_pipeline_args, "--lora", f"{lora}:0.8", "--record-paths")
    assert status == 0
    assert not np.array_equal(pixels(image), folders_image)
    record = read_metadata(image)
    (entry,) = record["model"]["loras"]
    assert entry["name"] == "pytorch_lora_weights" and entry["weight"] == 0.8 and entry["model"] == str(lora)
    with Image.open(image) as opened:
        assert "<lora:pytorch_lora_weights:0.8>" in opened.info["parameters"].splitlines()[0]
    assert main(["reproduce", str(image), "-o", str(tmp_path / "again"), "--quiet"]) == 0
    assert "identical pixels" in capsys.readouterr().out


def test_lora_weights_and_several_loras(render, files, tiny_pipeline_args, folders_image):
    status, zero = render(*tiny_pipeline_args, "--lora", f"{files / 'detail'}:0", out="zero")
    assert status == 0 and np.array_equal(pixels(zero), folders_image)  # weight 0: no change
    _, one = render(*tiny_pipeline_args, "--lora", str(files / "detail"), out="one")
    _, two = render(*tiny_pipeline_args, "--lora", str(files / "detail"), "--lora", f"{files / 'other'}:0.5", out="two")
    assert not np.array_equal(pixels(one), pixels(two))
    names = [entry["model"] for entry in read_metadata(two)["model"]["loras"]]
    assert names == ["detail", "other"]  # folders by name: no local paths in shared images


def test_reproduce_asks_for_a_lora_whose_path_is_not_recorded(render, files, tiny_pipeline_args, tmp_path, capsys):
    lora = str(files / "detail")
    status, image = render(*tiny_pipeline_args, "--lora", f"{lora}:0.7")
    assert status == 0
    again = ["reproduce", str(image), "-o", str(tmp_path / "again"), "--quiet", *tiny_pipeline_args]
    assert main(again) == 2
    error = capsys.readouterr().err
    assert "local LoRA 'detail'" in error and "set --lora to it" in error
    assert main([*again, "--lora", f"{lora}:0.7"]) == 0
    assert "identical pixels" in capsys.readouterr().out


def test_bad_loras_are_one_line_errors(render, files, tiny_pipeline_args, tmp_path, capsys):
    status, image = render(*tiny_pipeline_args, "--lora", str(tmp_path / "missing.safetensors"))
    assert status == 2 and "missing.safetensors: no such LoRA file" in capsys.readouterr().err
    assert not image.parent.exists()  # checked before anything is written
    status, _ = render(*tiny_pipeline_args, "--lora", f"{files / 'detail'}:99")
    assert status == 2 and "the weight of --lora" in capsys.readouterr().err
    status, _ = render(*tiny_pipeline_args, "--lora", str(files))
    assert status == 2 and "a LoRA folder with" in capsys.readouterr().err


def test_loras_without_peft_say_how_to_get_it(tiny_pipeline_dir, files, monkeypatch):
    import importlib.util

    from sq2img.generation import Generator

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *rest: None if name == "peft" else real(name, *rest))
    with pytest.raises(Sq2imgError, match=r"need the peft package: pip install 'sq2img\[lora\]'"):
        Generator(tiny_pipeline_dir / "model", tiny_pipeline_dir / "controlnet", device="cpu", loras=[files / "detail"])


# -- a saved ControlNet pipeline -----------------------------------------------------------------------
def test_model_folder_of_a_controlnet_pipeline_uses_its_controlnet(render, tiny_pipeline_dir, folders_image, tmp_path,
                                                                    capsys):  # fmt: skip
    from diffusers import ControlNetModel, StableDiffusionControlNetPipeline

    saved = tmp_path / "controlnet_pipeline"
    controlnet = ControlNetModel.from_pretrained(tiny_pipeline_dir / "controlnet")
    pipeline = StableDiffusionControlNetPipeline.from_pretrained(tiny_pipeline_dir / "model", controlnet=controlnet)
    pipeline.save_pretrained(saved, safe_serialization=True)
    status, image = render("--model", str(saved))  # offline: no default ControlNet to download
    assert status == 0 and np.array_equal(pixels(image), folders_image)
    assert read_metadata(image)["controlnets"][0]["model"] == "controlnet"
    assert main(["reproduce", str(image), "-o", str(tmp_path / "again"), "--quiet", "--model", str(saved)]) == 0
    assert "identical pixels" in capsys.readouterr().out
    assert models.saved_controlnets(saved) == [str(saved / "controlnet")] and models.saved_controlnets(tmp_path) == []


# -- fp16 variants ---------------------------------------------------------------------------------
def test_fp16_loads_the_fp16_files_where_there_are_some(tiny_pipeline_dir, tmp_path):
    import torch
    from diffusers import ControlNetModel, UNet2DConditionModel

    folder = shutil.copytree(tiny_pipeline_dir / "model", tmp_path / "model")
    unet = UNet2DConditionModel.from_pretrained(folder / "unet")
    with torch.no_grad():  # fp16 files that differ from the full-precision ones, to see which were loaded
        unet.conv_in.weight.add_(1.0)
    unet.to(torch.float16).save_pretrained(folder / "unet", variant="fp16")
    controlnet = str(tiny_pipeline_dir / "controlnet")
    assert models.weights_variant(folder, torch.float16) == "fp16"
    assert models.weights_variant(folder, torch.float32) is None
    assert models.weights_variant(controlnet, torch.float16) is None  # no fp16 files: the full ones, cast
    original = UNet2DConditionModel.from_pretrained(tiny_pipeline_dir / "model" / "unet").conv_in.weight
    for dtype, shift in ((torch.float16, 1.0), (torch.float32, 0.0)):
        pipeline = models.load_pipeline(folder, "sd", {"depth": controlnet}, dtype, offline=True)
        assert pipeline.unet.dtype == dtype and isinstance(pipeline.controlnet, ControlNetModel)
        loaded = pipeline.unet.conv_in.weight.float()
        assert torch.allclose(loaded, original + shift, atol=1e-2)


def test_fp16_variant_of_a_hub_repository_from_its_cached_files(monkeypatch):
    import torch

    listings = {"org/with": ["unet/diffusion_pytorch_model.fp16.safetensors", "model_index.json"], "org/without": []}
    monkeypatch.setattr(models, "hub_files", lambda name, offline=None: listings[name])
    assert models.weights_variant("org/with", torch.float16) == "fp16"
    assert models.weights_variant("org/without", torch.float16) is None
    assert models.FP16_FILE.search("text_encoder/model.fp16-00001-of-00002.safetensors")


# -- no hub: fail fast ---------------------------------------------------------------------------------
@pytest.fixture
def online_but_unreachable(monkeypatch):
    """Downloads on (no HF_HUB_OFFLINE), the hub at an address that does not resolve."""
    from huggingface_hub import constants

    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    monkeypatch.setattr(constants, "ENDPOINT", "https://sq2img-no-such-hub.invalid")
    monkeypatch.setattr(hub, "_HUB_PROBES", {})


def test_unreachable_hub_means_the_cache_at_once(online_but_unreachable, monkeypatch):
    from huggingface_hub import file_download

    asked = []
    real = file_download.hf_hub_download

    def download(*args, **kwargs):
        asked.append(kwargs.get("local_files_only"))
        return real(*args, **kwargs)

    monkeypatch.setattr(file_download, "hf_hub_download", download)
    monkeypatch.setattr("huggingface_hub.hf_hub_download", download)
    assert not hub.hub_reachable() and hub.local_files_only(None)
    with pytest.raises(Sq2imgError) as caught:
        models.read_model_config("sq2img-tests/no-such-model", "model_index.json")
    assert asked == [True]  # straight to the cache: no retries of a hub that cannot be resolved
    message = str(caught.value)
    assert "the Hub could not be reached" in message and "go online once" in message and "\n" not in message


def test_hub_probe_gives_up_within_its_timeout(monkeypatch):
    import time

    class Hanging:  # a resolver or connection that hangs
        def head(self, url, timeout):
            time.sleep(2)
            raise OSError("timed out")

    monkeypatch.setattr("huggingface_hub.utils.get_session", lambda: Hanging())
    monkeypatch.setattr(hub, "_HUB_PROBES", {})
    assert hub.hub_reachable(timeout=0.1) is False  # unreachable after 0.1 s, not 2
    assert hub.hub_reachable(timeout=0.1) is False  # kept: not asked again


def test_local_models_never_probe_the_hub(online_but_unreachable, tiny_pipeline_dir, monkeypatch):
    monkeypatch.setattr(hub, "hub_reachable", lambda timeout=None: pytest.fail("probed the hub"))
    assert hub.local_files_only(None, tiny_pipeline_dir / "model") is False


# -- edit and batch take the same models ---------------------------------------------------------
def test_edit_with_a_single_file_model_and_a_lora(files, tiny_pipeline_dir, tmp_path):
    script = tmp_path / "edits.sqe"
    script.write_text("camera front\nrender original\nmove label:sofa by 0.3 0 0\nrender moved\n")
    out = tmp_path / "edit"
    argv = ["edit", str(SCENE), str(script), "-o", str(out), "--gl", "raycast", "--size", "64x64", "--steps", "2"]
    model = ["--model", str(files / "model.safetensors"), "--model-config", str(tiny_pipeline_dir / "model")]
    model += ["--controlnet", str(tiny_pipeline_dir / "controlnet"), "--lora", f"{files / 'detail'}:0.6"]
    assert main([*argv, *model, "--quiet"]) == 0
    record = read_metadata(out / "02_moved.png")
    assert record["model"]["model"] == "model.safetensors"
    assert [(lora["name"], lora["weight"]) for lora in record["model"]["loras"]] == [("detail", 0.6)]


def test_batch_jobs_carry_loras_and_old_job_names_stay(files, tiny_pipeline_dir, tmp_path, capsys):
    from sq2img.views import Job, plan

    (job,) = plan(SCENE, cameras=["front"], prompts=["a"], size="64x64", steps=2)
    with_lora = Job.from_dict({**job.to_dict(), "loras": [f"{files / 'detail'}:0.5"]})
    assert with_lora.hash != job.hash and with_lora.model_key != job.model_key
    import hashlib
    import json

    new = ("scene", "loras", "model_config", "controlnet_config", "sampler", "init_image", "init_image_sha256")
    new += ("strength", "carry_from", "carry_strength", "control_windows")
    before = {key: value for key, value in job.to_dict().items() if key not in new}
    canonical = json.dumps(before, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    assert job.hash == hashlib.sha256(canonical.encode()).hexdigest()  # unset new fields: the names jobs had before
    with pytest.raises(Sq2imgError, match="`loras` must be a list"):
        Job.from_dict({**job.to_dict(), "loras": "detail"})
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        f'scenes = ["{SCENE}"]\ncameras = ["front"]\nprompts = ["a cosy room"]\nsize = "64x64"\nsteps = 2\n'
        f'model = "{tiny_pipeline_dir / "model"}"\ncontrolnets = {{ depth = "{tiny_pipeline_dir / "controlnet"}" }}\n'
        f'loras = ["{files / "detail"}:0.5"]\n'
    )
    out = tmp_path / "batch"
    assert main(["batch", str(sweep), "-o", str(out), "--gl", "raycast", "--quiet", "--threads", "1"]) == 0
    (image,) = (out / "images").glob("*.png")
    assert read_metadata(image)["model"]["loras"][0]["weight"] == 0.5
