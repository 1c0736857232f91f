"""Image metadata: the ``sq2img`` JSON record and A1111 ``parameters`` text of generated PNGs.

:func:`attach_metadata` stores both in ``image.info``; :func:`save_image` writes them as PNG text
chunks (atomically); :func:`read_metadata` reads the record back, so an image can be regenerated
from its file. :func:`scene_metadata` is the scene, camera and rendering part of a record.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import limits
from .errors import Sq2imgError
from .io import StrPath, atomic_path, check_input_file

if TYPE_CHECKING:
    from collections.abc import Iterable

    from PIL import Image

METADATA_KEY = "sq2img"
PARAMETERS_KEY = "parameters"
SAMPLER = "UniPC"  # what records written before options.sampler existed were made with


def image_sha256(image: Image.Image) -> str:
    """SHA-256 of an image's RGB pixels and size (independent of PNG compression)."""
    array = np.asarray(image.convert("RGB"))
    return hashlib.sha256(f"{array.shape}".encode() + array.tobytes()).hexdigest()


def file_sha256(path: StrPath) -> str:
    """SHA-256 of a file's bytes (read in chunks: checkpoints are gigabytes)."""
    with open(path, "rb") as handle:
        return hashlib.file_digest(handle, "sha256").hexdigest()


def infotext_value(text: object) -> str:
    """A value as A1111 writes it in infotext: JSON-quoted when it holds a comma, colon, quote or newline."""
    text = str(text)
    return json.dumps(text, ensure_ascii=False) if any(c in text for c in ',:"\n') else text


CHECKPOINT_SUFFIXES = (".safetensors", ".ckpt", ".pt", ".pth", ".bin")


def a1111_model_name(model: object) -> str:
    """A recorded model as A1111 names it: a file by its name without the extension, an absolute path by
    its last component, a hub id or folder name as given."""
    path = Path(str(model))
    name = path.name if path.is_absolute() else str(model)
    return Path(name).stem if Path(name).suffix in CHECKPOINT_SUFFIXES else name


def _unit_field(text):
    """A value inside a ControlNet unit, which the extension splits at commas and ``": "`` without quoting."""
    return "".join("_" if c in ',:"\n' else c for c in str(text))


def controlnet_unit_text(index: int, unit: dict[str, Any]) -> str:
    """One ControlNet unit in the A1111 ControlNet extension's infotext form (what it pastes back).

    ``ControlNet 0: "Module: none, Model: control_v11f1p_sd15_depth [HASH], Weight: 1, Resize Mode:
    Crop and Resize, Low Vram: False, Guidance Start: 0, Guidance End: 1, Pixel Perfect: False, Control
    Mode: Balanced"``. The module (the extension's preprocessor) is ``none``: sq2img renders the control
    image itself. The model is named as the extension names its files: the hub repository's or the
    folder's name, then the extension's short hash of the weights file where there is one file
    (:func:`sq2img.generation.fingerprints.controlnet_hash`).
    """
    name = _unit_field(Path(a1111_model_name(unit["model"])).name)  # a hub id's repository name
    model = f"{name} [{unit['model_hash']}]" if unit.get("model_hash") else name
    fields = {
        "Module": "none",
        "Model": model,
        "Weight": f"{unit['scale']:g}",
        "Resize Mode": "Crop and Resize",
        "Low Vram": "False",
        "Guidance Start": f"{unit['start']:g}",
        "Guidance End": f"{unit['end']:g}",
        "Pixel Perfect": "False",
        "Control Mode": "Balanced",
    }
    return f"ControlNet {index}: " + json.dumps(", ".join(f"{k}: {v}" for k, v in fields.items()), ensure_ascii=False)


def region_lock_text(record: dict[str, Any]) -> list[str]:
    """The ``Region lock`` infotext field of a region-locked edit step (empty list for other images).

    ``Region lock: "Mode: locked, Regenerated: 4.2%, Margin: 16, Previous: 01_first.png, Mask:
    02_moved_mask.png"``; ``Mode: unchanged`` for a step that reused the previous image.
    """
    lock = (record.get("edit") or {}).get("region_lock") or {}
    if lock.get("mode") not in ("locked", "unchanged"):
        return []
    fields = {"Mode": lock["mode"], "Regenerated": f"{100 * lock.get('regenerated_fraction', 0):.1f}%"}
    if lock["mode"] == "locked":
        fields["Margin"] = f"{lock.get('margin_px', 0):g}"
    previous = lock.get("previous_images") or []
    fields["Previous"] = " ".join(Path(name).name for name in previous)
    if lock.get("mask"):
        fields["Mask"] = Path(lock["mask"]).name
    text = ", ".join(f"{key}: {_unit_field(value)}" for key, value in fields.items())
    return ["Region lock: " + json.dumps(text, ensure_ascii=False)]


def carry_text(record: dict[str, Any]) -> list[str]:
    """The ``Carry`` infotext field of a carried image (empty list for other images).

    ``Carry: "Source: 01_first.png, Source hash: 3f2a..., Strength: 0, Carried: 12.3%"``: the
    images it carried from (of this image's index) and their pixel hashes (first 10 hex digits).
    """
    carried = record.get("carry") or {}
    if not carried:
        return []
    index = int(record["options"].get("image_index", 0))
    sources = (carried.get("sources") or [[]] * (index + 1))[index]
    hashes = (carried.get("sources_sha256") or [[]] * (index + 1))[index]
    fields = {
        "Source": " ".join(Path(name).name for name in sources),
        "Source hash": " ".join(digest[:10] for digest in hashes),
        "Strength": f"{carried.get('strength', 0):g}",
        "Carried": f"{100 * carried.get('carried_fraction', 0):.1f}%",
    }
    text = ", ".join(f"{key}: {_unit_field(value)}" for key, value in fields.items())
    return ["Carry: " + json.dumps(text, ensure_ascii=False)]


def lora_tags(loras: Iterable[dict[str, Any]]) -> str:
    """A1111's prompt tags for a record's LoRAs: ``<lora:detail:0.7> <lora:style:1>``."""
    return " ".join(f"<lora:{lora['name']}:{lora['weight']:g}>" for lora in loras)


def parameters_text(record: dict[str, Any]) -> str:
    """The A1111-style ``parameters`` text of a metadata record: A1111's fields in its order, one
    ``ControlNet N`` field per unit (the ControlNet extension's form), the region lock of an edit step."""
    options, model = record["options"], record["model"]
    fields = [
        f"Steps: {options['steps']}",
        f"Sampler: {options.get('sampler') or SAMPLER}",
        f"CFG scale: {options['guidance_scale']:g}",
        f"Seed: {options['seed']}",
        f"Size: {options['width']}x{options['height']}",
        *([f"Model hash: {model['model_hash']}"] if model.get("model_hash") else []),
        f"Model: {infotext_value(a1111_model_name(model['model']))}",
        *([f"Denoising strength: {options['strength']:g}"] if "strength" in options else []),
        *(controlnet_unit_text(index, unit) for index, unit in enumerate(record["controlnets"])),
        *region_lock_text(record),
        *carry_text(record),
        f"Version: sq2img {record['version']}",
    ]
    lines = [" ".join(filter(None, [record["prompt"], lora_tags(model.get("loras") or [])]))]
    if record["negative_prompt"]:
        lines.append(f"Negative prompt: {record['negative_prompt']}")
    lines.append(", ".join(fields))
    return "\n".join(lines)


def attach_metadata(image: Image.Image, record: dict[str, Any]) -> Image.Image:
    """Store ``record`` (dict) and its A1111 text in ``image.info``; returns ``image``."""
    image.info[PARAMETERS_KEY] = parameters_text(record)
    image.info[METADATA_KEY] = json.dumps(record, sort_keys=True)
    return image


def save_image(image: Image.Image, path: StrPath) -> Path:
    """Write ``image`` as PNG atomically, with ``image.info``'s ``parameters`` and ``sq2img`` as text chunks."""
    from PIL.PngImagePlugin import PngInfo

    info = PngInfo()
    for key in (PARAMETERS_KEY, METADATA_KEY):
        if key in image.info:
            info.add_itxt(key, image.info[key])
    with atomic_path(path) as tmp:
        image.save(tmp, format="PNG", pnginfo=info)
    return Path(path)


def open_image(path: StrPath, what: str = "image") -> Image.Image:
    """Open a PNG/JPEG lazily after checking its size against :mod:`sq2img.limits`; one-line errors."""
    from PIL import Image

    if not Path(path).exists():
        raise Sq2imgError(f"{path}: no such file")
    check_input_file(path, what, limits.MAX_IMAGE_FILE_BYTES)  # not a FIFO (Image.open would hang) or a device
    try:
        image = Image.open(path)
    except FileNotFoundError:
        raise Sq2imgError(f"{path}: no such file") from None
    except Image.DecompressionBombError:
        raise Sq2imgError(f"{path}: the {what} is far too large to open (a decompression bomb?)") from None
    except (OSError, ValueError) as exc:
        raise Sq2imgError(f"{path}: cannot read {what} ({exc})") from None
    try:
        limits.check_size(*image.size)
    except Sq2imgError as exc:
        image.close()
        raise Sq2imgError(f"{path}: {what} of {image.size[0]}x{image.size[1]} pixels is too large ({exc})") from None
    return image


def read_metadata(path: StrPath) -> dict[str, Any]:
    """The ``sq2img`` record (dict) stored in a PNG written by :func:`save_image`."""
    with open_image(path) as image:
        text = image.info.get(METADATA_KEY)
    if text is None:
        raise Sq2imgError(f"{path}: no sq2img metadata (not an image written by sq2img render, or it was re-saved)")
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as exc:
        reason = "nested too deeply" if isinstance(exc, RecursionError) else str(exc)
        raise Sq2imgError(f"{path}: corrupt sq2img metadata ({reason})") from None
