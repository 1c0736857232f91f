"""Locating and loading models: hub ids or local folders, the base's family, ControlNet pairing.

Hub ids are read through the Hugging Face cache (downloading when online); folders must be
diffusers folders written by ``save_pretrained`` with safetensors weights. Errors name the model,
where it was looked for and the way out.
"""

import json
import os
from pathlib import Path

from ..errors import ModelUnavailable, Sq2imgError

DEFAULT_MODEL = "stable-diffusion-v1-5/stable-diffusion-v1-5"
DEFAULT_CONTROLNET = "lllyasviel/control_v11f1p_sd15_depth"
DEFAULT_SDXL_CONTROLNET = "diffusers/controlnet-depth-sdxl-1.0"
MODEL_ENV = "SQ2IMG_MODEL"
CONTROLNET_ENV = "SQ2IMG_CONTROLNET"
# The ControlNet each condition gets when none is given, per base family (SD 1.x/2.x, SDXL).
DEFAULT_CONTROLNETS = {
    "sd": {
        "depth": DEFAULT_CONTROLNET,
        "seg": "lllyasviel/control_v11p_sd15_seg",
        "normal": "lllyasviel/control_v11p_sd15_normalbae",
    },
    "sdxl": {"depth": DEFAULT_SDXL_CONTROLNET},
}


def base_model(model=None):
    """The base model to use: ``model``, else ``$SQ2IMG_MODEL``, else :data:`DEFAULT_MODEL` (str)."""
    return str(model or os.environ.get(MODEL_ENV) or DEFAULT_MODEL)


def is_offline(offline=None):
    """Whether downloads are off: ``offline`` when given, else the ``HF_HUB_OFFLINE`` variable."""
    if offline is not None:
        return bool(offline)
    return os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in ("1", "true", "yes", "on")


def hub_cache_folder():
    """The Hugging Face hub cache folder that downloads go to and offline loads look in."""
    from huggingface_hub import constants

    return constants.HF_HUB_CACHE


def parameter_for(condition=None):
    """How errors name the parameter choosing a model: ```model``` (None) or ```controlnets['seg']```."""
    return "`model`" if condition is None else f"`controlnets[{condition!r}]`"


def unavailable(name, role, offline, reason=None, condition=None):
    """The one-line error for a model that is neither a local folder nor obtainable from the hub.

    ``reason`` None means the hub could not be reached (or was not asked, when offline);
    ``condition`` is the ControlNet's (None for the base model).
    """
    where = f"the Hugging Face cache {hub_cache_folder()}"
    fix = f"set {parameter_for(condition)} to a local diffusers folder"
    if reason is None:
        state = "downloads are off (`offline` or HF_HUB_OFFLINE)" if offline else "the Hub could not be reached"
        return ModelUnavailable(
            f"{role} {name!r} is not in {where} and {state}; go online once to download it, or {fix}"
        )
    return ModelUnavailable(
        f"{role} {name!r} could not be had ({reason}) and is not in {where}; check the id (HF_TOKEN for gated"
        f" models), or {fix}"
    )


def hub_failure_reason(exc):
    """None when the hub was unreachable or not asked (offline), else a short description of ``exc``."""
    from huggingface_hub import errors as hub_errors

    if isinstance(exc, hub_errors.LocalEntryNotFoundError):
        return None
    return f"{type(exc).__name__}: {str(exc).splitlines()[0][:160]}" if str(exc) else type(exc).__name__


def read_model_config(name, filename, role="model", offline=None, condition=None):
    """The JSON config ``filename`` of a model given as a local folder or a hub id.

    Hub ids are read through the hub cache (downloading only that small file when online);
    ``condition`` names the ControlNet's condition in errors (None for the base model).

    Raises
    ------
    Sq2imgError
        Naming the model, the cache folder checked and the ways out when it cannot be had.
    """
    offline = is_offline(offline)
    folder = Path(name).expanduser()
    if folder.is_dir():
        path = folder / filename
        if not path.is_file():
            raise Sq2imgError(
                f"{folder}: no {filename}, so this is not a diffusers {role} folder;"
                f" set {parameter_for(condition)} to a folder written by save_pretrained() or a hub id"
            )
    elif folder.exists():
        raise Sq2imgError(f"{folder}: {parameter_for(condition)} must be a folder or a hub id, not a file")
    else:
        from huggingface_hub import hf_hub_download

        try:
            path = hf_hub_download(repo_id=str(name), filename=filename, local_files_only=offline)
        except Exception as exc:  # hub errors have many types (HTTP, validation, cache); all mean "not available"
            raise unavailable(name, role, offline, hub_failure_reason(exc), condition) from exc
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise Sq2imgError(f"{path}: unreadable {role} config ({exc}); re-download it or fix the folder") from None


def model_family(model, offline=None):
    """``"sdxl"`` or ``"sd"`` for a base model, from its own ``model_index.json`` and UNet config."""
    index = read_model_config(model, "model_index.json", "model", offline)
    class_name = str(index.get("_class_name", ""))
    if not class_name.startswith("StableDiffusion") or "unet" not in index:
        raise Sq2imgError(
            f"model {model!r} is a {class_name or 'non-diffusers'} pipeline; sq2img needs a Stable Diffusion"
            f" 1.x/2.x or SDXL base with a UNet, e.g. `model` = {DEFAULT_MODEL}"
        )
    unet = read_model_config(model, "unet/config.json", "model", offline)
    is_xl = "XL" in class_name or "text_encoder_2" in index or unet.get("addition_embed_type") == "text_time"
    return ("sdxl" if is_xl else "sd"), unet


def default_controlnet(family, condition="depth"):
    """The ControlNet a ``condition`` gets when none is given: the family's default (``$SQ2IMG_CONTROLNET`` for depth).

    Raises
    ------
    Sq2imgError
        When the family has no default for ``condition`` (naming the parameter to pass).
    """
    if condition == "depth" and os.environ.get(CONTROLNET_ENV):
        return os.environ[CONTROLNET_ENV]
    defaults = DEFAULT_CONTROLNETS[family]
    if condition not in defaults:
        name = "SDXL" if family == "sdxl" else "SD 1.5"
        known = ", ".join(defaults)
        raise Sq2imgError(
            f"there is no default {name} ControlNet for the {condition!r} condition (defaults exist for {known});"
            f" set `controlnets[{condition!r}]` to a hub id or folder of a {condition} ControlNet made for {name}"
        )
    return defaults[condition]


def controlnet_choices(controlnets):
    """``controlnets`` as a dict of condition name to ControlNet (hub id, folder or None for the default).

    A single id or folder (str or path) is the depth ControlNet; None is depth with its default.
    Order is kept: it is the order of the ControlNet units.
    """
    if controlnets is None or isinstance(controlnets, (str, os.PathLike)):
        return {"depth": controlnets}
    choices = dict(controlnets)
    if not choices:
        raise Sq2imgError("`controlnets` is empty; give at least one condition")
    return choices


def dtype_keyword():
    """``from_pretrained``'s dtype argument: ``dtype`` in recent diffusers, ``torch_dtype`` before."""
    from diffusers.utils import deprecation_utils

    return "dtype" if hasattr(deprecation_utils, "_resolve_dtype") else "torch_dtype"


def hub_revision(name, filename, cache_dir=None):
    """The commit of the cached hub snapshot holding ``name``'s ``filename``; None for folders and uncached ids."""
    if Path(name).expanduser().is_dir():
        return None
    from huggingface_hub import try_to_load_from_cache

    path = try_to_load_from_cache(str(name), filename, cache_dir=cache_dir)
    if not isinstance(path, str) or Path(path).parent.parent.name != "snapshots":
        return None
    return Path(path).parent.name


def model_record(name, record_paths=True):
    """How a model is recorded: hub ids as given; folders by name (absolute path with ``record_paths``)."""
    folder = Path(name).expanduser()
    if not folder.is_dir():
        return str(name)
    return str(folder.resolve()) if record_paths else folder.resolve().name


def folder_config_sha256(name, filename):
    """SHA-256 of a local model folder's ``filename`` (what identifies it without its path); None for hub ids."""
    from ..metadata import file_sha256

    path = Path(name).expanduser() / filename
    return file_sha256(path) if path.is_file() else None


# -- A1111's model hashes (for the infotext) ----------------------------------------------------
WEIGHTS_NAMES = ("diffusion_pytorch_model.safetensors", "diffusion_pytorch_model.fp16.safetensors")


def weights_file(name):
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


def a1111_short_hash(path):
    """The 8-hex-digit hash A1111's ControlNet extension names model files by (``name [hash]``):
    SHA-256 of the 64 KiB at offset 1 MiB (A1111's original ``model_hash``); cheap for any size."""
    import hashlib

    with open(path, "rb") as handle:
        handle.seek(0x100000)
        return hashlib.sha256(handle.read(0x10000)).hexdigest()[:8]


def a1111_model_hash(path):
    """A1111's ``Model hash`` of a checkpoint file: the first 10 hex digits of its SHA-256 (what civitai matches)."""
    from ..metadata import file_sha256

    return file_sha256(path)[:10]


def model_hash(name):
    """A1111's ``Model hash`` of a base model: for a single checkpoint file; None for diffusers folders and
    hub ids, which have no one file A1111 would hash (their record has the config SHA-256 or the revision)."""
    path = Path(name).expanduser()
    return a1111_model_hash(path) if path.is_file() else None


def controlnet_hash(name):
    """The ControlNet extension's short hash of a ControlNet's weights file (:func:`weights_file`), or None."""
    path = weights_file(name)
    return a1111_short_hash(path) if path is not None else None


# What from_pretrained raises for a broken or foreign model folder (a model_index.json naming an
# unknown library raises ValueError, missing classes AttributeError or ImportError).
LOAD_ERRORS = (OSError, ValueError, ImportError, AttributeError, KeyError)


def load_error(role, name, exc, offline, condition=None):
    """The one-line error for a ``from_pretrained`` of ``name`` that raised ``exc`` (one of :data:`LOAD_ERRORS`)."""
    reason = str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__
    if Path(name).expanduser().is_dir():
        return Sq2imgError(f"{name}: cannot load {role} ({reason}); sq2img loads safetensors diffusers folders only")
    cause = exc.__cause__ or exc.__context__
    if offline or "local cache" in reason or (cause is not None and hub_failure_reason(cause) is None):
        return unavailable(name, role, offline, condition=condition)
    return unavailable(name, role, offline, reason, condition)


def check_pairing(model, family, unet_config, controlnet, offline, condition="depth"):
    """Refuse a ControlNet built for another base (their cross-attention widths differ)."""
    config = read_model_config(controlnet, "config.json", "controlnet", offline, condition)
    base_width, control_width = unet_config.get("cross_attention_dim"), config.get("cross_attention_dim")
    if base_width != control_width:
        raise Sq2imgError(
            f"{condition} controlnet {controlnet!r} (cross-attention width {control_width}) does not fit model"
            f" {model!r} ({family}, width {base_width}); set {parameter_for(condition)} to a ControlNet made for"
            " that base"
        )


def resolve_controlnets(model, controlnets=None, offline=None):
    """The base's family and the ControlNet of each condition, checked against the base.

    Reads configs only (no weights), so it is cheap enough to run before anything is written.

    Parameters
    ----------
    model : str or path
    controlnets : str, path, dict of str to (str, path or None), or None
        See :func:`controlnet_choices`.

    Returns
    -------
    (str, dict of str to str, dict)
        Family, ``{condition: controlnet}`` in unit order, and the base's UNet config.
    """
    family, unet_config = model_family(model, offline)
    resolved = {}
    for condition, controlnet in controlnet_choices(controlnets).items():
        resolved[condition] = str(controlnet or default_controlnet(family, condition))
        check_pairing(model, family, unet_config, resolved[condition], offline, condition)
    return family, resolved, unet_config


def load_pipeline(model, family, controlnets, torch_dtype, offline, progress=True):
    """The ControlNet pipeline of ``family`` (SD or SDXL) for ``model`` and ``controlnets``, UniPC scheduler.

    ``controlnets`` maps conditions to ids or folders: one gives a plain ``ControlNetModel``, several
    diffusers' ``MultiControlNetModel`` (the pipeline then takes one control image, scale and
    guidance window per ControlNet, in this order). Loaded on the CPU in ``torch_dtype``; the
    caller moves it to its device.
    """
    from diffusers import (
        ControlNetModel,
        StableDiffusionControlNetPipeline,
        StableDiffusionXLControlNetPipeline,
        UniPCMultistepScheduler,
    )

    if not progress:
        from diffusers.utils import logging as diffusers_logging
        from transformers.utils import logging as transformers_logging

        diffusers_logging.disable_progress_bar()
        transformers_logging.disable_progress_bar()
    options = {dtype_keyword(): torch_dtype, "use_safetensors": True, "local_files_only": offline}
    pipeline_class = StableDiffusionXLControlNetPipeline if family == "sdxl" else StableDiffusionControlNetPipeline
    loaded = []
    for condition, controlnet in controlnets.items():
        try:
            loaded.append(ControlNetModel.from_pretrained(controlnet, **options))
        except LOAD_ERRORS as exc:
            raise load_error("controlnet", controlnet, exc, offline, condition) from exc
    try:
        pipeline = pipeline_class.from_pretrained(
            model, controlnet=loaded[0] if len(loaded) == 1 else loaded, **options
        )
    except LOAD_ERRORS as exc:
        raise load_error("model", model, exc, offline) from exc
    pipeline.scheduler = UniPCMultistepScheduler.from_config(pipeline.scheduler.config)
    pipeline.set_progress_bar_config(disable=True)  # sq2img's own bar covers steps and images
    return pipeline


def derived_pipeline(pipeline, sd_class, sdxl_class, purpose):
    """``sd_class`` or ``sdxl_class`` (by ``pipeline``'s family) built on a loaded ControlNet ``pipeline``'s components.

    diffusers' ``from_pipe``: no weights are loaded or copied, device and dtype stay ``pipeline``'s.
    ``purpose`` (inpainting, img2img) names the use in the error for a pipeline of another kind.
    """
    from diffusers import StableDiffusionControlNetPipeline, StableDiffusionXLControlNetPipeline

    if isinstance(pipeline, StableDiffusionXLControlNetPipeline):
        derived_class = sdxl_class
    elif isinstance(pipeline, StableDiffusionControlNetPipeline):
        derived_class = sd_class
    else:
        raise Sq2imgError(f"{purpose} needs a ControlNet pipeline, not {type(pipeline).__name__}")
    derived = derived_class.from_pipe(pipeline)
    derived.set_progress_bar_config(disable=True)  # the generator's bar covers the steps
    return derived
