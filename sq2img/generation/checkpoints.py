"""Single-file checkpoints: one ``.safetensors`` file holding a whole base model or one ControlNet.

Community checkpoints ship in this form (A1111's and ComfyUI's ``models/`` folders). diffusers
loads them with ``from_single_file``, converting the original (LDM) layout; the architecture's
configs come from a diffusers folder or hub repository of the same kind (the *config source*),
inferred from the file's tensor names unless given. The file's header is read here without
loading any tensor, so the kind and the configs are checked before anything is written.
"""

import functools
import hashlib
import os
from pathlib import Path

from ..errors import Sq2imgError, reason

SUFFIX = ".safetensors"
PICKLE_SUFFIXES = (".ckpt", ".pt", ".pth", ".bin")
# diffusers' names for the kinds of checkpoint (infer_diffusers_model_type) that sq2img loads.
BASE_KINDS = {"v1": "SD 1.x", "v2": "SD 2.x", "xl_base": "SDXL", "playground-v2-5": "SDXL (Playground v2.5)"}
CONTROLNET_KINDS = {
    "controlnet": "SD 1.x ControlNet",
    "controlnet_xl_large": "SDXL ControlNet",
    "controlnet_xl_mid": "SDXL ControlNet (mid)",
    "controlnet_xl_small": "SDXL ControlNet (small)",
}


def is_checkpoint_file(name: object) -> bool:
    """Whether ``name`` is an existing file (a single-file checkpoint) rather than a folder or hub id."""
    return Path(str(name)).expanduser().is_file()


class _Shapes:
    """Tensor names and shapes of a safetensors file, as the ``checkpoint[key].shape`` mapping diffusers reads."""

    def __init__(self, handle):
        self._handle, self._keys = handle, set(handle.keys())

    def __contains__(self, key):
        return key in self._keys

    def __iter__(self):
        return iter(self._keys)

    def keys(self):
        return self._keys

    def __getitem__(self, key):
        from types import SimpleNamespace

        return SimpleNamespace(shape=tuple(self._handle.get_slice(key).get_shape()))


def checkpoint_kind(path: str | os.PathLike[str], parameter: str) -> str:
    """diffusers' kind of a single-file checkpoint (``"v1"``, ``"xl_base"``, ``"controlnet"``, ...).

    Reads the safetensors header only. ``parameter`` names the option in errors (```model```).

    Raises
    ------
    Sq2imgError
        For pickled checkpoints (sq2img loads safetensors only) and unreadable files.
    """
    from diffusers.loaders.single_file_utils import infer_diffusers_model_type
    from safetensors import SafetensorError, safe_open

    path = Path(path).expanduser()
    if path.suffix.lower() in PICKLE_SUFFIXES:
        raise Sq2imgError(
            f"{path}: a pickled checkpoint ({path.suffix}), which can run code when loaded; sq2img loads"
            f" safetensors only: set {parameter} to the model's .safetensors file or a diffusers folder"
        )
    try:
        with safe_open(str(path), framework="pt") as handle:
            shapes = _Shapes(handle)
            keys = shapes.keys()
            if any(".lora" in key or key.startswith("lora_") for key in keys):
                return "lora"
            if {"input_hint_block.0.weight", "control_model.input_hint_block.0.weight"} & keys:
                return "controlnet"  # lllyasviel's original ControlNet layout, with or without its prefix
            kind = infer_diffusers_model_type(shapes)
            if kind == "v1" and not any(key.startswith("model.diffusion_model.") for key in keys):
                return "unknown"  # diffusers' fallback answer: no UNet of the original layout in it
            return kind
    except (SafetensorError, OSError, ValueError, KeyError) as exc:
        raise Sq2imgError(
            f"{path}: not a readable safetensors checkpoint ({reason(exc)}); set {parameter} to a .safetensors"
            " checkpoint, a diffusers folder or a hub id"
        ) from None


def config_source(
    path: str | os.PathLike[str],
    config: str | os.PathLike[str] | None,
    role: str,
    parameter: str,
    config_parameter: str,
) -> str:
    """The diffusers folder or hub id whose configs describe the checkpoint file ``path``.

    ``config`` (given by the user) wins; else diffusers' default repository for the file's kind
    (e.g. ``stable-diffusion-v1-5/stable-diffusion-v1-5`` for SD 1.x). ``role`` is ``"model"`` or
    ``"controlnet"``; a file of the other role is refused, naming the option it belongs to.
    """
    kind = checkpoint_kind(path, parameter)
    kinds, other, other_option = (
        (BASE_KINDS, CONTROLNET_KINDS, "a ControlNet (`controlnets`)")
        if role == "model"
        else (CONTROLNET_KINDS, BASE_KINDS, "the base model (`model`)")
    )
    if kind in other:
        raise Sq2imgError(f"{path}: is a {other[kind]} checkpoint, not a {role}; give it as {other_option}")
    if kind == "lora":
        raise Sq2imgError(f"{path}: is a LoRA, not a {role}; give it as a LoRA (`loras`) on a base model")
    if config:
        return str(config)
    if kind not in kinds:
        wanted = "an SD 1.x/2.x or SDXL base" if role == "model" else "an SD 1.x or SDXL ControlNet"
        described = "an unrecognised" if kind == "unknown" else f"a {kind!r}"
        raise Sq2imgError(
            f"{path}: {described} checkpoint, which sq2img does not load; it needs {wanted}, or set"
            f" {config_parameter} to a diffusers folder of the file's architecture"
        )
    from diffusers.loaders.single_file_utils import DIFFUSERS_DEFAULT_PIPELINE_PATHS

    return DIFFUSERS_DEFAULT_PIPELINE_PATHS[kind]["pretrained_model_name_or_path"]


@functools.lru_cache(maxsize=16)
def _sha256(path, size, mtime_ns):
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 24), b""):
            digest.update(block)
    return digest.hexdigest()


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a checkpoint file (A1111's full model hash), computed once per file version in a process."""
    path = Path(path).expanduser().resolve()
    stat = path.stat()
    return _sha256(str(path), stat.st_size, stat.st_mtime_ns)
