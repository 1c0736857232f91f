"""LoRA adapters on the base model, loaded with diffusers' LoRA loading (peft), each with its weight.

A LoRA is a ``.safetensors`` file, a folder holding one, or a hub repository
(``owner/repo``, or ``owner/repo/file.safetensors`` to pick one of its files). Several are
active together, each scaled by its weight (A1111's ``<lora:name:weight>``). Each image records
them (name, file hash, weight), so ``reproduce`` loads the same ones.
"""

import os
from collections.abc import Iterable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ModelUnavailable, Sq2imgError, reason
from ..limits import Names, check_number
from . import fingerprints, hub
from .checkpoints import file_sha256

LORA_FILE = "pytorch_lora_weights.safetensors"  # what diffusers' save_lora_weights writes
MAX_LORAS = 16
MAX_WEIGHT = 10.0  # absolute; negative weights subtract a LoRA, as in A1111


@dataclass(frozen=True)
class Lora:
    """A LoRA to apply: ``source`` (file, folder or hub id) and its ``weight`` (1.0: as trained)."""

    source: str
    weight: float = 1.0

    @property
    def name(self) -> str:
        """A1111's name for it: a file's stem (``detail.safetensors`` -> ``detail``), else the folder's or repo's."""
        path = Path(self.source)
        return path.stem if path.suffix.lower() == ".safetensors" else path.name


def parse_lora(text: object) -> Lora:
    """A :class:`Lora` from ``PATH_OR_ID[:WEIGHT]`` (``detail.safetensors:0.7``); a ':' not before a number is
    part of the path."""
    source, weight = str(text), 1.0
    head, colon, tail = source.rpartition(":")
    if colon:
        try:
            source, weight = head, float(tail)
        except ValueError:
            pass
    if not source:
        raise Sq2imgError(f"`loras`: {text!r} names no LoRA; use PATH_OR_ID[:WEIGHT]")
    return Lora(source, weight)


def as_loras(loras: Iterable[Any] | None, names: Names = None) -> tuple[Lora, ...]:
    """``loras`` as a tuple of checked :class:`Lora`: each a Lora, a ``PATH_OR_ID[:WEIGHT]`` string, a
    ``(source, weight)`` pair or a ``{"model": ..., "weight": ...}`` record. ``names`` maps parameters
    in errors (``loras[0].weight``) to what the caller calls them."""
    checked = []
    for index, item in enumerate(loras or ()):
        if isinstance(item, Lora):
            lora = item
        elif isinstance(item, (str, Path)):
            lora = parse_lora(item)
        elif isinstance(item, dict) and isinstance(item.get("model"), str):
            lora = Lora(item["model"], item.get("weight", 1.0))
        elif isinstance(item, (tuple, list)) and len(item) == 2 and isinstance(item[0], (str, Path)):
            lora = Lora(str(item[0]), item[1])
        else:
            raise Sq2imgError(f"`loras[{index}]` must be 'PATH_OR_ID[:WEIGHT]' or (path, weight), got {item!r}")
        weight = check_number(lora.weight, f"loras[{index}].weight", -MAX_WEIGHT, MAX_WEIGHT, names)
        checked.append(Lora(str(lora.source), weight))
    if len(checked) > MAX_LORAS:
        raise Sq2imgError(f"`loras` lists {len(checked)} LoRAs; at most {MAX_LORAS} can be active at once")
    return tuple(checked)


def _hub_parts(source):
    """``(repo, file or None)`` of a hub LoRA: ``owner/repo`` or ``owner/repo/path/in/repo.safetensors``."""
    parts = source.split("/")
    return "/".join(parts[:2]), ("/".join(parts[2:]) or None)


def local_lora_file(lora: Lora) -> Path | None:
    """The ``.safetensors`` file of a local ``lora`` (itself, or the one in its folder); None for a hub id.

    Touches no network, so callers check LoRAs with it before doing any work.

    Raises
    ------
    Sq2imgError
        For pickled files, folders without one LoRA file, and missing files.
    """
    path = Path(lora.source).expanduser()
    if path.is_file():
        if path.suffix.lower() != ".safetensors":
            raise Sq2imgError(f"{path}: sq2img loads LoRAs from .safetensors files only (no pickle); convert it")
        return path
    if path.is_dir():
        found = [path / LORA_FILE] if (path / LORA_FILE).is_file() else sorted(path.glob("*.safetensors"))
        if len(found) != 1:
            what = "no .safetensors file" if not found else f"{len(found)} .safetensors files"
            raise Sq2imgError(f"{path}: a LoRA folder with {what}; set `loras` to the LoRA's file itself")
        return found[0]
    looks_local = path.is_absolute() or lora.source.startswith((".", "~"))
    if looks_local or (path.suffix.lower() == ".safetensors" and len(path.parts) < 3):
        raise Sq2imgError(f"{path}: no such LoRA file; set `loras` to a .safetensors file, a folder or a hub id")
    return None


def lora_file(lora: Lora, offline: bool | None = None) -> Path:
    """The local ``.safetensors`` file of ``lora``: :func:`local_lora_file`, or downloaded from the hub.

    Raises
    ------
    Sq2imgError
        As :func:`local_lora_file`, and for LoRAs the hub cannot give (:class:`~sq2img.errors.ModelUnavailable`).
    """
    local_file = local_lora_file(lora)
    if local_file is not None:
        return local_file
    from huggingface_hub import hf_hub_download, list_repo_files

    repo, filename = _hub_parts(lora.source)
    local = hub.local_files_only(offline)
    try:
        if filename is None and not local:
            files = [name for name in list_repo_files(repo) if name.endswith(".safetensors") and "/" not in name]
            filename = LORA_FILE if LORA_FILE in files or len(files) != 1 else files[0]
        return Path(hf_hub_download(repo, filename or LORA_FILE, local_files_only=local))
    except Exception as exc:  # hub errors have many types (HTTP, validation, cache); all mean "not available"
        failure = hub.hub_failure_reason(exc)
        state = hub.hub_state(offline) if failure is None else failure
        raise ModelUnavailable(
            f"LoRA {lora.source!r} is neither a local file or folder nor in the Hugging Face cache"
            f" {hub.hub_cache_folder()} ({state}); set `loras` to a .safetensors file, or go online once"
            " (a repository with several files: owner/repo/FILE.safetensors)"
        ) from exc


def load_loras(pipeline: Any, loras: Iterable[Lora], offline: bool | None = None) -> list[tuple[Lora, Path]]:
    """Load ``loras`` (checked :class:`Lora` s) into ``pipeline`` as adapters scaled by their weights.

    Returns ``[(Lora, file)]``, the file each was loaded from.

    Raises
    ------
    Sq2imgError
        When peft is missing, or a LoRA does not fit the pipeline's base model.
    """
    import importlib.util

    if not loras:
        return []
    if importlib.util.find_spec("peft") is None:
        raise Sq2imgError("`loras` need the peft package: pip install 'sq2img[lora]' (or pip install peft)")
    loaded, names = [], []
    for index, lora in enumerate(loras):
        file = lora_file(lora, offline)
        names.append(f"lora_{index}")
        try:
            with _quiet_diffusers():
                pipeline.load_lora_weights(str(file), adapter_name=names[-1])
        except (ValueError, KeyError, OSError, RuntimeError) as exc:
            raise Sq2imgError(
                f"{lora.source}: cannot load this LoRA into the base model ({reason(exc)}); `loras` must be LoRAs"
                " trained for the base model's family (SD 1.x or SDXL)"
            ) from None
        loaded.append((lora, file))
    pipeline.set_adapters(names, adapter_weights=[lora.weight for lora in loras])
    return loaded


@contextmanager
def _quiet_diffusers():
    """No notes about what is expected here: a UNet-only LoRA, several adapters on one model (peft warns)."""
    import warnings

    from diffusers.utils import logging

    level = logging.get_verbosity()
    logging.set_verbosity_error()
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Already found a `peft_config`", category=UserWarning)
            yield
    finally:
        logging.set_verbosity(level)


def lora_record(lora: Lora, file: str | os.PathLike[str], record_paths: bool = False) -> dict[str, Any]:
    """What an image records about a LoRA: A1111 name, source (a local one by name, or absolute path with
    ``record_paths``), the file's SHA-256, hub revision and weight."""
    local = hub.is_local(lora.source)
    repo, filename = _hub_parts(lora.source)
    return {
        "name": lora.name,
        "model": fingerprints.model_record(lora.source, record_paths),
        "sha256": file_sha256(file),
        "revision": None if local else hub.hub_revision(repo, filename or Path(file).name),
        "weight": float(lora.weight),
    }
