"""A tiny random Stable Diffusion 1.x + ControlNet pipeline, to run every generation command offline.

:func:`build_demo_model` writes ``model/`` (a StableDiffusionPipeline saved with
``save_pretrained``), ``controlnet/`` and ``controlnet_seg/`` (two different random ControlNets,
for one or two units), all safetensors, a few hundred kilobytes in all, and a README saying what
it is. Its weights are random: **it draws noise**, never a picture. It exists so that ``render``,
``edit``, ``batch``, ``reproduce`` and the app can be tried end to end without weights (``sq2img
demo-model DIR``, then ``--model DIR/model --controlnet DIR/controlnet``), and it is the pipeline
the tests run on. Every image drawn with it gets a warning (:func:`is_demo_model`).

The configs follow diffusers' own ControlNet pipeline tests (``get_dummy_components``), shrunk
further: a 64x64 image in 2 steps takes well under a second on a CPU.
"""

import json
import os
from pathlib import Path
from typing import Any

from ..errors import Sq2imgError
from ..io import TEMP_MARK, make_folder
from .models import component_bars_hidden

# Written into each folder of the demo model; its presence is what marks a model as the demo one.
DEMO_MARK = "sq2img_demo_model.json"
DEMO_WARNING = "this model draws noise: random weights of sq2img's demo model (sq2img demo-model), not a real one"
TINY_VOCAB_CHARACTERS = [chr(code) for code in range(33, 127)]
FOLDERS = ("model", "controlnet", "controlnet_seg")

README = """# sq2img demo model: random weights, this model draws noise

Written by `sq2img demo-model`. A tiny Stable Diffusion 1.x pipeline (`model/`) and two ControlNets
(`controlnet/`, `controlnet_seg/`) with random weights, in diffusers' `save_pretrained` layout
(safetensors). Every sq2img generation command runs with it offline, end to end, in about a second
per 64x64 image on a CPU, and **every image it draws is noise**: use it to try the commands and
their outputs (control images, metadata, reproduce, batch datasets), not to judge images.

    sq2img render examples/living_room.sq.json --model {root}/model --controlnet {root}/controlnet \\
        --size 64x64 --steps 2 -o out/

or set `SQ2IMG_MODEL={root}/model` and `SQ2IMG_CONTROLNET={root}/controlnet`. For real images use
real weights (the default model downloads once when online; see the README's Models section).
"""


def is_demo_model(name: object) -> bool:
    """Whether ``name`` (a model or ControlNet: path or hub id) is a folder written by :func:`build_demo_model`."""
    folder = Path(str(name)).expanduser()
    return folder.is_dir() and (folder / DEMO_MARK).is_file()


def write_char_tokenizer(folder: Path) -> int:
    """Write a character-level CLIP tokenizer to ``folder``: printable ASCII with and without the
    end-of-word mark, no merges. Returns its vocabulary size."""
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for suffix in ("", "</w>"):
        for character in TINY_VOCAB_CHARACTERS:
            vocab[character + suffix] = len(vocab)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "vocab.json").write_text(json.dumps(vocab))
    (folder / "merges.txt").write_text("#version: 0.2\n")
    (folder / "tokenizer_config.json").write_text(json.dumps({"model_max_length": 77}))
    return len(vocab)


def random_controlnet(unet: Any, seed: int | None = None) -> Any:
    """A ControlNet for ``unet`` whose zero convolutions are random (so its control image matters)."""
    import torch
    from diffusers import ControlNetModel

    if seed is not None:
        torch.manual_seed(seed)
    controlnet = ControlNetModel.from_unet(unet, conditioning_embedding_out_channels=(16, 32))
    with torch.no_grad():  # zero convolutions start at 0 by design; random ones make the control image matter
        zero_convs = [*controlnet.controlnet_down_blocks, controlnet.controlnet_mid_block]
        for conv in [*zero_convs, controlnet.controlnet_cond_embedding.conv_out]:
            torch.nn.init.normal_(conv.weight, std=0.3)
    return controlnet


def save_sd_with_controlnet(
    root: Path, vae: Any, text_encoder: Any, tokenizer: Any, unet: Any, controlnet: Any
) -> Path:
    """Save an SD 1.5-style pipeline of these components (UniPC, no safety checker) to ``root/model``
    and ``controlnet`` to ``root/controlnet``, both as safetensors; returns ``root``."""
    from diffusers import StableDiffusionPipeline, UniPCMultistepScheduler

    pipeline = StableDiffusionPipeline(
        vae=vae,
        text_encoder=text_encoder,
        tokenizer=tokenizer,
        unet=unet,
        scheduler=UniPCMultistepScheduler(steps_offset=1),
        safety_checker=None,
        feature_extractor=None,
        requires_safety_checker=False,
    )
    pipeline.save_pretrained(root / "model", safe_serialization=True)  # type: ignore[attr-defined]  # diffusers: lazily typed
    controlnet.save_pretrained(root / "controlnet", safe_serialization=True)
    return root


def build_demo_model(root: str | Path, mark: bool = True) -> Path:
    """Write the tiny random pipeline to ``root`` (``model/``, ``controlnet/``, ``controlnet_seg/``).

    Deterministic (torch seeds 0 and 1): the same weights on every call. With ``mark`` (the
    default) each folder carries :data:`DEMO_MARK`, so that every image drawn with it is said to be
    noise, and ``root/README.md`` says what the folders are; the test suite builds it unmarked, to
    keep its output about what each test checks. Returns ``root`` as a Path.
    """
    root = Path(root).expanduser()
    with component_bars_hidden():
        _build(root)
    if mark:
        note = json.dumps({"sq2img_demo_model": 1, "warning": DEMO_WARNING}) + "\n"
        for folder in FOLDERS:
            (root / folder / DEMO_MARK).write_text(note)
        (root / "README.md").write_text(README.format(root=root))
    return root


def _build(root: Path) -> None:
    """:func:`build_demo_model`'s components, saved."""
    import torch
    from diffusers import AutoencoderKL, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

    torch.manual_seed(0)
    vocab_size = write_char_tokenizer(root / "vocab")
    tokenizer = CLIPTokenizer.from_pretrained(root / "vocab")
    text_encoder = CLIPTextModel(
        CLIPTextConfig(
            bos_token_id=0,
            eos_token_id=1,
            pad_token_id=1,
            hidden_size=32,
            intermediate_size=37,
            num_attention_heads=4,
            num_hidden_layers=2,
            vocab_size=vocab_size,
            max_position_embeddings=77,
        )
    )
    unet = UNet2DConditionModel(
        block_out_channels=(4, 8),
        layers_per_block=1,
        sample_size=32,
        in_channels=4,
        out_channels=4,
        down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"),
        up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"),
        cross_attention_dim=32,
        attention_head_dim=2,
        norm_num_groups=1,
    )
    controlnet = random_controlnet(unet)
    vae = AutoencoderKL(
        block_out_channels=[4, 8],
        in_channels=3,
        out_channels=3,
        down_block_types=["DownEncoderBlock2D", "DownEncoderBlock2D"],
        up_block_types=["UpDecoderBlock2D", "UpDecoderBlock2D"],
        latent_channels=4,
        norm_num_groups=2,
    )
    save_sd_with_controlnet(root, vae, text_encoder, tokenizer, unet, controlnet)
    random_controlnet(unet, seed=1).save_pretrained(root / "controlnet_seg", safe_serialization=True)


def is_complete_demo_model(root: str | Path) -> bool:
    """Whether ``root`` holds every folder of a marked demo model (:func:`build_demo_model`)."""
    return all(is_demo_model(Path(root).expanduser() / folder) for folder in FOLDERS)


def write_demo_model(root: str | Path) -> tuple[Path, bool]:
    """Build the demo model into the new folder ``root`` atomically; returns ``(root, written)``.

    It is built in a temporary folder beside ``root`` and renamed into place, so an interrupted
    build leaves nothing half-written. A ``root`` that already holds a complete demo model is left
    as it is (``written`` False: the build is deterministic, it would be the same).

    Raises
    ------
    Sq2imgError
        When ``root`` exists and is not an empty folder or a demo model, or cannot be written.
    """
    import shutil
    import tempfile

    root = Path(root).expanduser()
    if is_complete_demo_model(root):
        return root, False
    if root.exists() and not (root.is_dir() and not any(root.iterdir())):
        raise Sq2imgError(f"{root}: exists and is not an empty folder; choose a new folder for the demo model")
    make_folder(root.parent, "folder for the demo model")
    building = Path(tempfile.mkdtemp(prefix=f".{root.name}{TEMP_MARK}", dir=root.parent))
    try:
        umask = os.umask(0)
        os.umask(umask)
        building.chmod(0o777 & ~umask)  # mkdtemp's is 0700: the folder gets the mode mkdir would give it
        build_demo_model(building)
        if root.exists():
            root.rmdir()  # empty, checked above
        os.replace(building, root)
    except OSError as exc:
        why = exc.strerror or exc
        raise Sq2imgError(f"{root}: cannot write the demo model ({why}); choose another folder") from None
    finally:
        shutil.rmtree(building, ignore_errors=True)
    return root, True
