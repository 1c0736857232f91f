"""What identifies a model in an image's record and its A1111 infotext: names, SHA-256s, A1111's hashes."""

import os
from pathlib import Path

from ..metadata import file_sha256
from . import checkpoints


def model_record(name: object, record_paths: bool = True) -> str:
    """How a model is recorded: hub ids as given; folders and files by name (absolute path with ``record_paths``)."""
    path = Path(str(name)).expanduser()
    if not path.exists():
        return str(name)
    return str(path.resolve()) if record_paths else path.resolve().name


def local_sha256(name: str | os.PathLike[str], filename: str) -> str | None:
    """What identifies a local model without its path: SHA-256 of a folder's ``filename``, or of a
    single-file checkpoint itself; None for hub ids."""
    if checkpoints.is_checkpoint_file(name):
        return checkpoints.file_sha256(name)
    path = Path(str(name)).expanduser() / filename
    return file_sha256(path) if path.is_file() else None


WEIGHTS_NAMES = ("diffusion_pytorch_model.safetensors", "diffusion_pytorch_model.fp16.safetensors")


def weights_file(name: str | os.PathLike[str]) -> Path | None:
    """The one safetensors weights file of a ControlNet: the file itself, the folder's, or the cached hub
    snapshot's (``diffusion_pytorch_model[.fp16].safetensors``); None when sharded or not on disk."""
    path = Path(name).expanduser()
    if path.is_file():
        return path
    if path.is_dir():
        found = [path / weights for weights in WEIGHTS_NAMES if (path / weights).is_file()]
        return found[0] if found else None
    from huggingface_hub import try_to_load_from_cache

    for weights in WEIGHTS_NAMES:
        cached = try_to_load_from_cache(str(name), weights)
        if isinstance(cached, str):
            return Path(cached)
    return None


def a1111_short_hash(path: str | os.PathLike[str]) -> str:
    """The 8-hex-digit hash A1111's ControlNet extension names model files by (``name [hash]``):
    SHA-256 of the 64 KiB at offset 1 MiB (A1111's original ``model_hash``); cheap for any size."""
    import hashlib

    with open(path, "rb") as handle:
        handle.seek(0x100000)
        return hashlib.sha256(handle.read(0x10000)).hexdigest()[:8]


def a1111_model_hash(path: str | os.PathLike[str]) -> str:
    """A1111's ``Model hash`` of a checkpoint file: the first 10 hex digits of its SHA-256 (what civitai
    matches); the SHA-256 is the one the single-file record has, computed once per file version."""
    return checkpoints.file_sha256(path)[:10]


def model_hash(name: str | os.PathLike[str]) -> str | None:
    """A1111's ``Model hash`` of a base model: for a single checkpoint file; None for diffusers folders and
    hub ids, which have no one file A1111 would hash (their record has the config SHA-256 or the revision)."""
    return a1111_model_hash(name) if checkpoints.is_checkpoint_file(name) else None


def controlnet_hash(name: str | os.PathLike[str]) -> str | None:
    """The ControlNet extension's short hash of a ControlNet's weights file (:func:`weights_file`), or None."""
    path = weights_file(name)
    return a1111_short_hash(path) if path is not None else None
