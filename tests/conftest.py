"""Shared test setup: no hub access, and a tiny random ControlNet + Stable Diffusion pipeline on disk.

``tiny_pipeline_dir`` (session-scoped) is a folder holding ``model/`` (a StableDiffusionPipeline
saved with ``save_pretrained``), ``controlnet/`` and ``controlnet_seg/`` (two different random
ControlNetModels, for one or two units), all safetensors: sq2img's demo model
(:func:`sq2img.generation.demo_model.build_demo_model`, ``sq2img demo-model DIR``). Pass
them as ``--model DIR/model --controlnet DIR/controlnet``; ``tiny_pipeline_args`` is that argv list.
The models are random and a few hundred kilobytes, so a 64x64 image in 2 steps takes well under a
second on a CPU.
"""

import os

# Before anything imports huggingface_hub, which reads this once.
os.environ["HF_HUB_OFFLINE"] = "1"

import numpy as np  # noqa: E402
import pytest  # noqa: E402

# The tiny pipeline is the library's demo model (`sq2img demo-model`): the tests run what users can try.
# Tests and benchmarks import build_tiny_pipeline and save_sd_with_controlnet from here.
from sq2img.generation.demo_model import build_demo_model as build_tiny_pipeline  # noqa: E402, F401
from sq2img.generation.demo_model import save_sd_with_controlnet, write_char_tokenizer  # noqa: E402, F401


def build_tiny_sdxl_pipeline(root, second_width=32):
    """Like :func:`build_tiny_pipeline`, for SDXL: two text encoders and a ``text_time`` UNet (diffusers' tests).

    ``second_width`` is the second text encoder's hidden size (SDXL's differ in width, which diffusers'
    single-file conversion tells them apart by); the UNet attends to both, concatenated.
    """
    import torch
    from diffusers import (
        AutoencoderKL,
        ControlNetModel,
        StableDiffusionXLPipeline,
        UNet2DConditionModel,
        UniPCMultistepScheduler,
    )
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTextModelWithProjection, CLIPTokenizer

    torch.manual_seed(0)
    vocab_size = write_char_tokenizer(root / "vocab")
    tokenizer = CLIPTokenizer.from_pretrained(root / "vocab")
    text = {"bos_token_id": 0, "eos_token_id": 1, "pad_token_id": 1, "intermediate_size": 37}
    text.update(num_attention_heads=4, num_hidden_layers=2, vocab_size=vocab_size, max_position_embeddings=77)
    unet = UNet2DConditionModel(
        block_out_channels=(4, 8),
        layers_per_block=1,
        sample_size=32,
        down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"),
        up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"),
        attention_head_dim=2,
        norm_num_groups=1,
        use_linear_projection=True,
        addition_embed_type="text_time",
        addition_time_embed_dim=8,
        projection_class_embeddings_input_dim=6 * 8 + 32,  # six size/crop numbers, then the pooled text embedding
        cross_attention_dim=32 + second_width,  # both encoders' hidden states, concatenated
    )
    vae = AutoencoderKL(
        block_out_channels=[4, 8],
        down_block_types=["DownEncoderBlock2D"] * 2,
        up_block_types=["UpDecoderBlock2D"] * 2,
        latent_channels=4,
        norm_num_groups=2,
    )
    pipeline = StableDiffusionXLPipeline(
        vae=vae,
        text_encoder=CLIPTextModel(CLIPTextConfig(**text, hidden_size=32)),
        text_encoder_2=CLIPTextModelWithProjection(CLIPTextConfig(**text, hidden_size=second_width, projection_dim=32)),
        tokenizer=tokenizer,
        tokenizer_2=tokenizer,
        unet=unet,
        scheduler=UniPCMultistepScheduler(steps_offset=1),
    )
    pipeline.save_pretrained(root / "model", safe_serialization=True)
    ControlNetModel.from_unet(unet, conditioning_embedding_out_channels=(16, 32)).save_pretrained(root / "controlnet")
    return root


# Batched and one-at-a-time images run other kernels (GEMM blocking follows the batch shape), so
# they agree only within this: measured 1 level in 1-2 of 4096 pixels on two CPUs (docs/batch.md).
BATCH_LEVELS = 2  # largest difference in any channel, in levels of 255
BATCH_PIXEL_SHARE = 0.001  # share of pixels that may differ at all


def assert_batch_close(batched, alone):
    """Assert two (H, W, 3) uint8 images agree within the batch tolerance above (not bit for bit)."""
    difference = np.abs(np.asarray(batched, dtype=int) - np.asarray(alone, dtype=int))
    moved = int((difference.max(axis=-1) > 0).sum())
    pixels = difference.shape[0] * difference.shape[1]
    assert difference.max() <= BATCH_LEVELS and moved <= BATCH_PIXEL_SHARE * pixels, (
        f"batched image off by up to {difference.max()} levels in {moved} of {pixels} pixels"
    )


@pytest.fixture(scope="session")
def tiny_pipeline_dir(tmp_path_factory):
    """Folder with ``model/`` and ``controlnet/``: a tiny random SD 1.x-style pipeline (see module docstring)."""
    return build_tiny_pipeline(tmp_path_factory.mktemp("tiny_pipeline"), mark=False)  # no "draws noise" lines


@pytest.fixture(scope="session")
def tiny_pipeline_args(tiny_pipeline_dir):
    """``["--model", DIR/model, "--controlnet", DIR/controlnet]`` for the sq2img CLI."""
    return ["--model", str(tiny_pipeline_dir / "model"), "--controlnet", str(tiny_pipeline_dir / "controlnet")]


@pytest.fixture(scope="module")
def single_torch_thread():
    """Run a module's tiny-model work on one torch thread: far faster than several on a busy, shared CPU."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# -- renderers shared by the rendering tests ------------------------------------------------------
def gl_platform_name():
    """The GL platform to test: PyOpenGL binds one per process, so reuse the bound one, else pick as "auto" does."""
    from sq2img.render import platform

    return platform.bound_platform() or ("egl" if platform.gpu_egl_device_count() else "osmesa")


def _renderer(backend):
    from sq2img.render import Renderer

    with Renderer(backend) as renderer:
        yield renderer


@pytest.fixture(scope="module")
def gl():
    yield from _renderer(gl_platform_name())


@pytest.fixture(scope="module")
def ray():
    yield from _renderer("raycast")


@pytest.fixture(params=["gl", "raycast"])
def renderer(request, gl, ray):
    """Each test runs on the GL backend and on the ray caster."""
    return gl if request.param == "gl" else ray
