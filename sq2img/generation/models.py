"""Locating and loading models: hub ids, local folders or single files, the base's family, ControlNet pairing.

Hub ids are read through the Hugging Face cache (downloading when online; when the Hub cannot be
reached the cache is used at once, :func:`local_files_only`); folders must be diffusers folders
written by ``save_pretrained`` with safetensors weights; a ``.safetensors`` file is a single-file
checkpoint (:mod:`.checkpoints`). Errors name the model, where it was looked for and the way out.
"""

import contextlib
import json
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ..errors import ModelUnavailable, Sq2imgError, gather, raise_problems
from . import checkpoints
from .hub import (
    hub_cache_folder,
    hub_failure_reason,
    hub_files,
    hub_state,
    local_files_only,
    looks_like_path,
    missing_path,
)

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


def base_model(model: object = None) -> str:
    """The base model to use: ``model``, else ``$SQ2IMG_MODEL``, else :data:`DEFAULT_MODEL` (str)."""
    return str(model or os.environ.get(MODEL_ENV) or DEFAULT_MODEL)


def parameter_for(condition: str | None = None) -> str:
    """How errors name the parameter choosing a model: ```model``` (None) or ```controlnets['seg']```."""
    return "`model`" if condition is None else f"`controlnets[{condition!r}]`"


def config_parameter(role: str) -> str:
    """The parameter giving a single-file checkpoint's configs: ```model_config``` or ```controlnet_config```."""
    return "`model_config`" if role == "model" else "`controlnet_config`"


def unavailable(
    name: object, role: str, offline: bool | None, reason: str | None = None, condition: str | None = None
) -> ModelUnavailable:
    """The one-line error for a model that is neither a local folder nor obtainable from the hub.

    ``reason`` None means the hub could not be reached (or was not asked, when offline);
    ``condition`` is the ControlNet's (None for the base model).
    """
    where = f"the Hugging Face cache {hub_cache_folder()}"
    fix = f"set {parameter_for(condition)} to a local diffusers folder"
    if reason is None:
        return ModelUnavailable(
            f"{role} {name!r} is not in {where} and {hub_state(offline)}; go online once to download it, or {fix}"
        )
    return ModelUnavailable(
        f"{role} {name!r} could not be had ({reason}) and is not in {where}; check the id (HF_TOKEN for gated"
        f" models), or {fix}"
    )


def read_model_config(
    name: str | os.PathLike[str],
    filename: str,
    role: str = "model",
    offline: bool | None = None,
    condition: str | None = None,
    parameter: str | None = None,
) -> dict[str, Any]:
    """The JSON config ``filename`` of a model given as a local folder or a hub id.

    Hub ids are read through the hub cache (downloading only that small file when online);
    ``condition`` names the ControlNet's condition in errors (None for the base model),
    ``parameter`` overrides the parameter errors name (a single file's config source).

    Raises
    ------
    Sq2imgError
        Naming the model, the cache folder checked and the ways out when it cannot be had.
    """
    parameter = parameter or parameter_for(condition)
    folder = Path(name).expanduser()
    if folder.is_dir():
        path = folder / filename
        if not path.is_file():
            raise Sq2imgError(
                f"{folder}: no {filename}, so this is not a diffusers {role} folder;"
                f" set {parameter} to a folder written by save_pretrained() or a hub id"
            )
    elif folder.exists():
        raise Sq2imgError(f"{folder}: {parameter} must be a diffusers folder or a hub id, not a file")
    elif looks_like_path(name):
        raise missing_path(name, parameter)
    else:
        from huggingface_hub import hf_hub_download

        try:
            path = hf_hub_download(  # type: ignore[assignment]  # a str path; Path(path) below takes either
                repo_id=str(name), filename=filename, local_files_only=local_files_only(offline)
            )
        except Exception as exc:  # hub errors have many types (HTTP, validation, cache); all mean "not available"
            raise unavailable(name, role, offline, hub_failure_reason(exc), condition) from exc
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise Sq2imgError(f"{path}: unreadable {role} config ({exc}); re-download it or fix the folder") from None


def config_source(
    name: str | os.PathLike[str],
    config: str | os.PathLike[str] | None = None,
    role: str = "model",
    condition: str | None = None,
) -> str:
    """Where ``name``'s configs are read: ``name`` itself, or for a single-file checkpoint its config source."""
    if not checkpoints.is_checkpoint_file(name):
        return str(name)
    return checkpoints.config_source(name, config, role, parameter_for(condition), config_parameter(role))


def read_config(
    name: str | os.PathLike[str],
    filename: str,
    role: str = "model",
    offline: bool | None = None,
    condition: str | None = None,
    config: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """:func:`read_model_config` of a folder or hub id, or of a single-file checkpoint's config source.

    ``config`` is the folder or hub id with the configs of a checkpoint file (None: inferred from
    its tensors, :func:`sq2img.generation.checkpoints.config_source`).
    """
    source = config_source(name, config, role, condition)
    if source == str(name):
        return read_model_config(name, filename, role, offline, condition)
    try:
        return read_model_config(source, filename, role, offline, condition, config_parameter(role))
    except ModelUnavailable as exc:
        reason = None if exc.__cause__ is None else hub_failure_reason(exc.__cause__)
        why = (
            f"is not in the Hugging Face cache {hub_cache_folder()} and {hub_state(offline)}"
            if reason is None
            else f"could not be had ({reason})"
        )
        raise ModelUnavailable(
            f"{name}: this single-file checkpoint takes its {role} configs from {source!r}, which {why}; set"
            f" {config_parameter(role)} to a local diffusers folder (or hub id) of the same architecture, e.g. one"
            " written by save_pretrained(), or go online once"
        ) from None


def model_family(
    model: str | os.PathLike[str], offline: bool | None = None, config: str | os.PathLike[str] | None = None
) -> tuple[str, dict[str, Any]]:
    """``"sdxl"`` or ``"sd"`` for a base model, from its own ``model_index.json`` and UNet config.

    A single-file checkpoint's come from its config source (``config``, else inferred).
    """
    index = read_config(model, "model_index.json", "model", offline, config=config)
    class_name = str(index.get("_class_name", ""))
    if not class_name.startswith("StableDiffusion") or "unet" not in index:
        raise Sq2imgError(
            f"model {model!r} is a {class_name or 'non-diffusers'} pipeline; sq2img needs a Stable Diffusion"
            f" 1.x/2.x or SDXL base with a UNet, e.g. `model` = {DEFAULT_MODEL}"
        )
    unet = read_config(model, "unet/config.json", "model", offline, config=config)
    is_xl = "XL" in class_name or "text_encoder_2" in index or unet.get("addition_embed_type") == "text_time"
    return ("sdxl" if is_xl else "sd"), unet


def default_controlnet(family: str, condition: str = "depth") -> str:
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


def controlnet_choices(controlnets: Any) -> dict[str, Any]:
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


def dtype_keyword() -> str:
    """``from_pretrained``'s dtype argument: ``dtype`` in recent diffusers, ``torch_dtype`` before."""
    from diffusers.utils import deprecation_utils

    return "dtype" if hasattr(deprecation_utils, "_resolve_dtype") else "torch_dtype"


# What from_pretrained raises for a broken or foreign model folder (a model_index.json naming an
# unknown library raises ValueError, missing classes AttributeError or ImportError).
LOAD_ERRORS = (OSError, ValueError, ImportError, AttributeError, KeyError)


def library_reason(exc: BaseException, length: int = 200) -> str:
    """The telling line of a library's error: its first, unless that opens a module's multi-line repr
    (``[ControlNetModel(`` ... ``)] is of type: <class 'list'>, but should be ...``), then its last."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    if not lines:
        return type(exc).__name__
    if len(lines) > 1 and lines[0].endswith(("(", "[", "{")):
        return "a component " + lines[-1].lstrip(")]} ")[:length]
    return lines[0][:length]


def load_error(
    role: str, name: str | os.PathLike[str], exc: BaseException, offline: bool | None, condition: str | None = None
) -> Sq2imgError:
    """The one-line error for a ``from_pretrained`` of ``name`` that raised ``exc`` (one of :data:`LOAD_ERRORS`)."""
    reason = library_reason(exc)
    if checkpoints.is_checkpoint_file(name):
        return Sq2imgError(
            f"{name}: cannot load this single-file {role} checkpoint ({reason}); set {config_parameter(role)} to a"
            " diffusers folder of the file's architecture"
        )
    if Path(name).expanduser().is_dir():
        return Sq2imgError(f"{name}: cannot load {role} ({reason}); sq2img loads safetensors diffusers folders only")
    cause = exc.__cause__ or exc.__context__
    unreached = cause is not None and hub_failure_reason(cause) is None
    if local_files_only(offline) or "local cache" in reason or unreached:
        return unavailable(name, role, offline, condition=condition)
    return unavailable(name, role, offline, reason, condition)


def check_pairing(
    model: object,
    family: str,
    unet_config: dict[str, Any],
    controlnet: str | os.PathLike[str],
    offline: bool | None,
    condition: str = "depth",
    controlnet_config: str | os.PathLike[str] | None = None,
) -> None:
    """Refuse a ControlNet built for another base (their cross-attention widths differ)."""
    config = read_config(controlnet, "config.json", "controlnet", offline, condition, controlnet_config)
    base_width, control_width = unet_config.get("cross_attention_dim"), config.get("cross_attention_dim")
    if base_width != control_width:
        raise Sq2imgError(
            f"{condition} controlnet {controlnet!r} (cross-attention width {control_width}) does not fit model"
            f" {model!r} ({family}, width {base_width}); set {parameter_for(condition)} to a ControlNet made for"
            " that base"
        )


def saved_controlnets(model: object) -> list[str]:
    """The ControlNets saved inside a base model folder (``controlnet/``, then ``controlnet_1/``, ...).

    That is what ``save_pretrained`` of a ControlNet pipeline writes (one folder per unit of a
    multi-ControlNet one); empty for hub ids, files and plain base folders.
    """
    folder = Path(str(model)).expanduser()
    if not folder.is_dir():
        return []
    saved, index = [], 0
    while (folder / (f"controlnet_{index}" if index else "controlnet") / "config.json").is_file():
        saved.append(str(folder / (f"controlnet_{index}" if index else "controlnet")))
        index += 1
    return saved


def resolve_controlnets(
    model: str | os.PathLike[str],
    controlnets: Any = None,
    offline: bool | None = None,
    model_config: str | os.PathLike[str] | None = None,
    controlnet_config: str | os.PathLike[str] | None = None,
) -> tuple[str, dict[str, str], dict[str, Any]]:
    """The base's family and the ControlNet of each condition, checked against the base.

    Reads configs only (no weights), so it is cheap enough to run before anything is written.
    A unit given no ControlNet takes the one saved in the model folder at its position
    (:func:`saved_controlnets`), else the family's default.

    Parameters
    ----------
    model : str or path
    controlnets : str, path, dict of str to (str, path or None), or None
        See :func:`controlnet_choices`.
    model_config, controlnet_config : str or path, optional
        Config sources of single-file checkpoints (see :func:`read_config`).

    Returns
    -------
    (str, dict of str to str, dict)
        Family, ``{condition: controlnet}`` in unit order, and the base's UNet config.
    """
    family, unet_config = model_family(model, offline, model_config)
    saved = saved_controlnets(model)
    resolved = {}
    for index, (condition, controlnet) in enumerate(controlnet_choices(controlnets).items()):
        default = saved[index] if index < len(saved) else None
        resolved[condition] = str(controlnet or default or default_controlnet(family, condition))
        check_pairing(model, family, unet_config, resolved[condition], offline, condition, controlnet_config)
    return family, resolved, unet_config


def check_model_choices(
    model: str | os.PathLike[str],
    controlnets: Any = None,
    offline: bool | None = None,
    model_config: str | os.PathLike[str] | None = None,
    controlnet_config: str | os.PathLike[str] | None = None,
) -> None:
    """Refuse, with every problem at once, a base model and ControlNets that cannot be had or do not fit.

    As :func:`resolve_controlnets` (configs only, no weights: cheap enough before any work), but a
    missing base does not hide missing ControlNets: each is checked alone.

    Raises
    ------
    sq2img.errors.Problems
        One line per model that is missing, unreadable or built for another base.
    """
    problems: list[str] = []
    found = gather(problems, model_family, model, offline, model_config)
    family, unet_config = found if found else (None, None)
    saved = saved_controlnets(model) if found else []
    for index, (condition, controlnet) in enumerate((gather(problems, controlnet_choices, controlnets) or {}).items()):
        default = saved[index] if index < len(saved) else None
        name = controlnet or default or (family and gather(problems, default_controlnet, family, condition))
        if name and family:
            pairing = (model, family, unet_config, str(name), offline, condition, controlnet_config)
            gather(problems, check_pairing, *pairing)
        elif name:
            gather(problems, read_config, str(name), "config.json", "controlnet", offline, condition, controlnet_config)
    raise_problems(problems)


# -- fp16 weight files ----------------------------------------------------------------------------
FP16_FILE = re.compile(r"\.fp16(-\d+-of-\d+)?\.safetensors$")  # diffusers' variant names, sharded too


def weights_variant(name: str | os.PathLike[str], torch_dtype: Any, offline: bool | None = None) -> str | None:
    """``"fp16"`` when loading in float16 and the folder or hub repository ``name`` has fp16 weight files.

    Those are half the download and load straight into fp16; without them (or in other dtypes,
    or for single files) None: the full-precision files are loaded and cast.
    """
    import torch

    if torch_dtype != torch.float16 or checkpoints.is_checkpoint_file(name):
        return None
    folder = Path(str(name)).expanduser()
    files = [path.name for path in folder.rglob("*.safetensors")] if folder.is_dir() else hub_files(name, offline)
    return "fp16" if any(FP16_FILE.search(file) for file in files) else None


# -- loading -------------------------------------------------------------------------------------
def load_errors(name: object) -> tuple[type[BaseException], ...]:
    """What loading ``name`` raises for a broken or foreign model: :data:`LOAD_ERRORS`, and for a single file
    diffusers' missing-component error and RuntimeError (weights whose shapes do not fit the configs)."""
    if not checkpoints.is_checkpoint_file(name):
        return LOAD_ERRORS
    from diffusers.loaders.single_file_utils import SingleFileComponentError

    return (*LOAD_ERRORS, SingleFileComponentError, RuntimeError)


def load_controlnet(
    controlnet: str | os.PathLike[str],
    torch_dtype: Any,
    offline: bool | None,
    condition: str = "depth",
    config: str | os.PathLike[str] | None = None,
) -> Any:
    """One ``ControlNetModel``: a diffusers folder or hub id (its fp16 variant where it has one), or a single file."""
    from diffusers import ControlNetModel

    options = {dtype_keyword(): torch_dtype, "local_files_only": local_files_only(offline, controlnet)}
    try:
        if checkpoints.is_checkpoint_file(controlnet):
            source = config_source(controlnet, config, "controlnet", condition)
            options["local_files_only"] = local_files_only(offline, source)
            return ControlNetModel.from_single_file(str(controlnet), config=source, **options)
        variant = weights_variant(controlnet, torch_dtype, offline)
        return ControlNetModel.from_pretrained(controlnet, use_safetensors=True, variant=variant, **options)
    except load_errors(controlnet) as exc:
        raise load_error("controlnet", controlnet, exc, offline, condition) from exc


def load_pipeline(
    model: str | os.PathLike[str],
    family: str,
    controlnets: dict[str, str],
    torch_dtype: Any,
    offline: bool | None,
    model_config: str | os.PathLike[str] | None = None,
    controlnet_config: str | os.PathLike[str] | None = None,
) -> Any:
    """The ControlNet pipeline of ``family`` (SD or SDXL) for ``model`` and ``controlnets``, UniPC scheduler.

    ``controlnets`` maps conditions to ids, folders or single files: one gives a plain
    ``ControlNetModel``, several diffusers' ``MultiControlNetModel`` (the pipeline then takes one
    control image, scale and guidance window per ControlNet, in this order). A single-file base
    goes through ``from_single_file`` with its config source (``model_config``, else inferred);
    in fp16, folders and hub ids with fp16 files load those (:func:`weights_variant`). Loaded on
    the CPU in ``torch_dtype``; the caller moves it to its device.
    The libraries' own loading bars are hidden (:func:`component_bars_hidden`).
    """
    with component_bars_hidden():
        return _load_pipeline(model, family, controlnets, torch_dtype, offline, model_config, controlnet_config)


DEBUG_ENV = "SQ2IMG_DEBUG"  # set by the CLI's --debug: libraries' own progress bars show too


@contextlib.contextmanager
def component_bars_hidden() -> Iterator[None]:
    """diffusers' and transformers' own bars ("Loading pipeline components", shards) hidden in the block.

    sq2img's bars cover the work; with ``$SQ2IMG_DEBUG`` set (``--debug``) they show. The
    libraries' previous setting is restored afterwards.
    """
    from diffusers.utils import logging as diffusers_logging
    from transformers.utils import logging as transformers_logging

    if os.environ.get(DEBUG_ENV):
        yield
        return
    shown = [(lib, lib.is_progress_bar_enabled()) for lib in (diffusers_logging, transformers_logging)]
    for lib, _ in shown:
        lib.disable_progress_bar()
    try:
        yield
    finally:
        for lib, enabled in shown:
            if enabled:
                lib.enable_progress_bar()


def _load_pipeline(model, family, controlnets, torch_dtype, offline, model_config, controlnet_config):
    """:func:`load_pipeline`'s loading, its libraries' bars hidden."""
    from diffusers import (
        StableDiffusionControlNetPipeline,
        StableDiffusionXLControlNetPipeline,
        UniPCMultistepScheduler,
    )

    pipeline_class = StableDiffusionXLControlNetPipeline if family == "sdxl" else StableDiffusionControlNetPipeline
    loaded = [
        load_controlnet(controlnet, torch_dtype, offline, condition, controlnet_config)
        for condition, controlnet in controlnets.items()
    ]
    # several units as one MultiControlNetModel, not a list: a saved ControlNet pipeline folder as `model`
    # (its model_index.json names one ControlNetModel) then takes them in place of its own controlnet/
    options = {dtype_keyword(): torch_dtype, "controlnet": loaded[0] if len(loaded) == 1 else multi_controlnet(loaded)}
    try:
        if checkpoints.is_checkpoint_file(model):
            source = config_source(model, model_config)
            options["local_files_only"] = local_files_only(offline, source)
            pipeline = pipeline_class.from_single_file(str(model), config=source, **options)
        else:
            options["local_files_only"] = local_files_only(offline, model)
            variant = weights_variant(model, torch_dtype, offline)
            pipeline = pipeline_class.from_pretrained(model, use_safetensors=True, variant=variant, **options)
    except load_errors(model) as exc:
        raise load_error("model", model, exc, offline) from exc
    pipeline.scheduler = UniPCMultistepScheduler.from_config(pipeline.scheduler.config)
    pipeline.set_progress_bar_config(disable=True)  # sq2img's own bar covers steps and images
    return pipeline


def multi_controlnet(controlnets: list[Any]) -> Any:
    """diffusers' ``MultiControlNetModel`` of loaded ControlNets (units in order)."""
    try:
        from diffusers import MultiControlNetModel
    except ImportError:  # diffusers before 0.31 exports it from its pipelines only
        from diffusers.pipelines.controlnet import MultiControlNetModel  # type: ignore[attr-defined,no-redef]  # the old location

    return MultiControlNetModel(controlnets)


def derived_pipeline(pipeline: Any, sd_class: Any, sdxl_class: Any, purpose: str) -> Any:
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
    from diffusers.utils import logging

    # from_pipe casts every shared model to its dtype argument (float32 when none is given, which
    # turned an fp16 pipeline into fp32); given the pipeline's own the cast is a no-op, about which
    # diffusers still logs "modules ... should be kept in float32: []" once per model
    verbosity = logging.get_verbosity()
    logging.set_verbosity_error()
    try:
        derived = derived_class.from_pipe(pipeline, **{dtype_keyword(): pipeline.dtype})
    finally:
        logging.set_verbosity(verbosity)
    derived.set_progress_bar_config(disable=True)  # the generator's bar covers the steps
    return derived
