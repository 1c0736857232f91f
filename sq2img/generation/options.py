"""Generation options as frozen, checked values, and the arguments every ControlNet pipeline call
shares (text-to-image, inpainting, img2img).

Each option is declared once, as a field of one of three values, and checked once, when the value
is built (against :mod:`sq2img.limits`; errors name the library parameter, which the CLI maps to
its flags in one place, :func:`sq2img.cli.generation.generation_values`):

- :class:`ModelSpec`: what a :class:`~sq2img.generation.Generator` loads (base model, ControlNets,
  LoRAs, configs) and where (device, dtype, offload);
- :class:`ControlUnit`: one ControlNet unit of a call (condition, ControlNet, scale, window);
- :class:`SamplingOptions`: the rest of a request (prompts, style, steps, guidance, sampler, seed,
  size, number of images, init image and strength).

Each converts to and from its part of the image record (:mod:`sq2img.record`).
"""

import dataclasses
import os
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from .. import limits
from ..devices import check_device_name, check_dtype_name
from ..errors import Sq2imgError
from ..limits import check_strength
from ..sampler_names import DEFAULT_SAMPLER, sampler_key, sampler_name
from ..styles import Style
from .lora import as_loras
from .models import controlnet_choices

DEFAULT_STRENGTH = 0.75
"""A1111's default denoising strength: how far the init image is noised before denoising (1: fully)."""


# -- sizes ---------------------------------------------------------------------------------------
def round_size(width: int, height: int, multiple: int = 8) -> tuple[int, int]:
    """``(width, height)`` rounded to the nearest multiple of ``multiple`` (at least one multiple)."""
    rounded_width, rounded_height = (max(multiple, int(round(v / multiple)) * multiple) for v in (width, height))
    return rounded_width, rounded_height


def check_size(width: int, height: int, names: Mapping[str, str] | None = None) -> tuple[int, int]:
    """``(width, height)`` as ints: positive multiples of 8 (what the VAE needs) within :mod:`sq2img.limits`
    (errors call ``width`` and ``height`` by ``names``)."""
    if isinstance(width, int) and isinstance(height, int) and (width <= 0 or height <= 0 or width % 8 or height % 8):
        fixed = "x".join(str(v) for v in round_size(max(width, 8), max(height, 8)))
        raise Sq2imgError(f"image size {width}x{height} must be positive multiples of 8; use e.g. --size {fixed}")
    return limits.check_size(width, height, names)


# -- option values -------------------------------------------------------------------------------
_NAMES: ContextVar[MappingProxyType] = ContextVar("sq2img_parameter_names", default=MappingProxyType({}))


@contextmanager
def parameter_names(names: dict[str, str]) -> Iterator[None]:
    """Within the block, the option values' errors call their parameters by ``names``.

    The CLI names its flags (``{"steps": "--steps"}``), a record check its JSON paths
    (``{"steps": "options.steps"}``); parameters not in ``names`` keep their own names.
    """
    token = _NAMES.set(MappingProxyType({**_NAMES.get(), **names}))
    try:
        yield
    finally:
        _NAMES.reset(token)


def _named(parameter: str) -> str:
    return _NAMES.get().get(parameter, parameter)


def _text(value: Any, parameter: str, optional: bool = False) -> str | None:
    """``value`` as a string (a path as its string), else :class:`Sq2imgError` naming ``parameter``."""
    if value is None and optional:
        return None
    if not isinstance(value, (str, os.PathLike)):
        raise Sq2imgError(f"`{parameter}` must be a string, got {type(value).__name__}")
    return os.fspath(value)


@dataclass(frozen=True)
class ModelSpec:
    """What a :class:`~sq2img.generation.Generator` loads and where, checked when built.

    Attributes
    ----------
    model : str or None
        Base model: hub id, local diffusers folder or single-file ``.safetensors`` checkpoint
        (:mod:`~sq2img.generation.checkpoints`); None: ``$SQ2IMG_MODEL``, else
        :data:`~sq2img.generation.models.DEFAULT_MODEL`.
    controlnets : dict of str to (str or None)
        The ControlNet units in order: condition name (``depth``, ``seg``, ``normal``, see
        :mod:`sq2img.render.conditions`) -> hub id, folder or single file, None for the ControlNet saved
        in the model folder at that position (a saved ControlNet pipeline), else the family's
        default (:data:`~sq2img.generation.models.DEFAULT_CONTROLNETS`). A single id or folder
        given here is the depth unit's; None is depth with its default (``$SQ2IMG_CONTROLNET``,
        else ``lllyasviel/control_v11f1p_sd15_depth``, for SDXL ``diffusers/controlnet-depth-sdxl-1.0``).
    device : {"auto", "cuda", "cuda:N", "mps", "cpu"}
    dtype : {"auto", "fp16", "bf16", "fp32"}
        ``auto``: fp16 on GPUs, fp32 on the CPU. In fp16, folders and hub repositories that have
        fp16 weight files (``variant="fp16"``) load those.
    cpu_offload : bool
        Keep models on the CPU and move each to the GPU while it runs (less GPU memory, slower).
    offline : bool or None
        Never download; None follows ``HF_HUB_OFFLINE``.
    loras : tuple of Lora
        LoRA adapters on the base model (needs peft); given as ``PATH_OR_ID[:WEIGHT]`` strings,
        ``(source, weight)`` pairs or :class:`~sq2img.generation.lora.Lora`.
    model_config, controlnet_config : str or None
        For a single-file base model / single-file ControlNets: the diffusers folder or hub id
        whose configs describe the file (None: inferred from its tensors, e.g.
        ``stable-diffusion-v1-5/stable-diffusion-v1-5``, which must then be in the cache offline).
    record_paths : bool
        Record local model folders (and scene files) in image metadata by absolute path; by default
        only their names and hashes are recorded, so shared images do not reveal local paths.

    Whether the device exists, and the models themselves, are checked when loading
    (:class:`~sq2img.generation.Generator`); errors here name the parameter (``device``, ``loras[0].weight``).
    """

    model: str | None = None
    controlnets: dict = field(default_factory=lambda: {"depth": None})
    device: str = "auto"
    dtype: str = "auto"
    cpu_offload: bool = False
    offline: bool | None = None
    loras: tuple = ()
    model_config: str | None = None
    controlnet_config: str | None = None
    record_paths: bool = False

    def __post_init__(self) -> None:
        choices = controlnet_choices(self.controlnets)
        for condition, source in choices.items():
            if not isinstance(condition, str) or not condition:
                raise Sq2imgError(f"`controlnets` keys must be condition names, got {condition!r}")
            choices[condition] = _text(source, f"controlnets[{condition!r}]", optional=True)
        set_field = object.__setattr__
        set_field(self, "controlnets", choices)
        set_field(self, "model", _text(self.model, "model", optional=True) or None)
        for name in ("model_config", "controlnet_config"):
            set_field(self, name, _text(getattr(self, name), name, optional=True) or None)
        set_field(self, "loras", as_loras(self.loras, _NAMES.get()))
        check_device_name(self.device)
        check_dtype_name(self.dtype)
        for name in ("cpu_offload", "record_paths"):
            if not isinstance(getattr(self, name), bool):
                raise Sq2imgError(f"`{name}` must be True or False, got {getattr(self, name)!r}")
        if self.offline is not None and not isinstance(self.offline, bool):
            raise Sq2imgError(f"`offline` must be True, False or None, got {self.offline!r}")

    @property
    def conditions(self) -> tuple[str, ...]:
        """The units' conditions, in unit order."""
        return tuple(self.controlnets)

    def replace(self, **changes: Any) -> "ModelSpec":
        """A copy with ``changes`` applied (and checked)."""
        return dataclasses.replace(self, **changes)

    def to_record(self) -> dict:
        """The spec as JSON values (inverse of :meth:`from_record`); LoRAs as ``"SOURCE:WEIGHT"``."""
        record = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        record["controlnets"] = dict(self.controlnets)
        record["loras"] = [f"{lora.source}:{lora.weight}" for lora in self.loras]
        return record

    @classmethod
    def from_record(cls, record: dict) -> "ModelSpec":
        """A spec from :meth:`to_record`'s JSON; unknown keys are refused, naming them."""
        return cls(**_known_keys(cls, record, "model spec"))


@dataclass(frozen=True)
class ControlUnit:
    """One ControlNet unit of a call: its condition, ControlNet, strength and guidance window, checked when built.

    Attributes
    ----------
    condition : str
        The condition's name (:mod:`sq2img.render.conditions`).
    model : str or None
        Its ControlNet (hub id, folder or file) when the unit names one; None: the
        :class:`ModelSpec`'s (or the family's default).
    scale : float
        ControlNet strength, 0 to :data:`~sq2img.limits.MAX_CONTROLNET_SCALE`
        (``controlnet_conditioning_scale``); errors name it ``controlnet_scale['<condition>']``.
    start, end : float
        The fraction of the steps during which it acts, ``0 <= start < end <= 1``; errors name
        them ``control_start`` / ``control_end``.
    """

    condition: str = "depth"
    model: str | None = None
    scale: float = 1.0
    start: float = 0.0
    end: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.condition, str) or not self.condition:
            raise Sq2imgError(f"`condition` must be a condition name, got {self.condition!r}")
        set_field = object.__setattr__
        set_field(self, "model", _text(self.model, f"controlnets[{self.condition!r}]", optional=True))
        names, scale = _NAMES.get(), f"controlnet_scale[{self.condition!r}]"
        set_field(self, "scale", limits.check_number(self.scale, scale, 0.0, limits.MAX_CONTROLNET_SCALE, names))
        set_field(self, "start", limits.check_number(self.start, "control_start", 0.0, 1.0, names))
        set_field(self, "end", limits.check_number(self.end, "control_end", 0.0, 1.0, names))
        if not self.start < self.end:
            raise Sq2imgError(
                f"{_named('control_start')} {self.start:g} and {_named('control_end')} {self.end:g}"
                " must satisfy 0 <= start < end <= 1"
            )

    def to_record(self) -> dict:
        """The unit as a record's ``controlnets`` entry holds it: ``condition``, ``scale``, ``start``, ``end``
        (and ``model`` when the unit names one; the generator records the loaded model instead)."""
        record = {"condition": self.condition, "scale": self.scale, "start": self.start, "end": self.end}
        return {**record, **({"model": self.model} if self.model is not None else {})}

    @classmethod
    def from_record(cls, record: dict) -> "ControlUnit":
        """A unit from a record's ``controlnets`` entry (other keys, the model's hashes, are ignored)."""
        return cls(record["condition"], record.get("model"), record["scale"], record["start"], record["end"])


def units_for(
    conditions: Sequence[str],
    controlnet_scale: Any = 1.0,
    control_start: float = 0.0,
    control_end: float = 1.0,
) -> tuple[ControlUnit, ...]:
    """The :class:`ControlUnit` of each condition, in order, from :meth:`Generator.generate`'s keywords.

    ``controlnet_scale`` is one scale for every unit, a list in unit order or a dict by condition
    (:func:`by_unit`); the window is every unit's.
    """
    scales = by_unit(controlnet_scale, tuple(conditions), "controlnet_scale", True)
    return tuple(
        ControlUnit(condition, None, scale, control_start, control_end)
        for condition, scale in zip(conditions, scales, strict=True)
    )


@dataclass(frozen=True)
class SamplingOptions:
    """What one generation request draws, beside its control images and models; checked when built.

    Attributes
    ----------
    prompt, negative_prompt : str
        Of any length with A1111 weights (:mod:`sq2img.generation.prompts`); the user's text, before
        any ``style``.
    style : str, Style or None
        A preset (:mod:`sq2img.styles`) applied to the prompt pair when drawing; recorded by name.
    steps : int
        Denoising steps, 1 to :data:`~sq2img.limits.MAX_STEPS`.
    guidance_scale : float
        Classifier-free guidance, 0 to :data:`~sq2img.limits.MAX_GUIDANCE_SCALE`.
    sampler : str
        A :data:`~sq2img.generation.samplers.SAMPLERS` key (any A1111 spelling is accepted and
        normalised; None: UniPC).
    seed : int
        Image ``i`` uses ``seed + i``; all of them within :data:`~sq2img.limits.SEED_RANGE`.
    width, height : int or None
        Output size, multiples of 8; None: the control images' size rounded to 8.
    num_images : int
        Images per request, 1 to :data:`~sq2img.limits.MAX_IMAGES`.
    init_image : InitImage, path, PIL.Image, (H, W, 3) uint8 array or None
        Start from this image instead of noise (ControlNet img2img).
    strength : float or None
        With ``init_image``: its denoising strength in (0, 1], leaving at least one step; None
        without one (the default, :data:`DEFAULT_STRENGTH`, is filled in).

    Errors name the parameter: ``steps``, ``seed``, ``width``, ```strength```.
    """

    prompt: str = ""
    negative_prompt: str = ""
    style: Any = None
    steps: int = 30
    guidance_scale: float = 7.5
    sampler: str = DEFAULT_SAMPLER
    seed: int = 0
    width: int | None = None
    height: int | None = None
    num_images: int = 1
    init_image: Any = None
    strength: float | None = None

    def __post_init__(self) -> None:
        set_field = object.__setattr__
        set_field(self, "prompt", _text(self.prompt or "", "prompt"))
        set_field(self, "negative_prompt", _text(self.negative_prompt or "", "negative_prompt"))
        if self.style is not None and not isinstance(self.style, (str, Style)):
            raise Sq2imgError(f"`style` must be a preset's name or a Style, got {type(self.style).__name__}")
        names = _NAMES.get()
        set_field(self, "steps", limits.check_integer(self.steps, "steps", 1, limits.MAX_STEPS, names))
        guidance = limits.check_number(self.guidance_scale, "guidance_scale", 0.0, limits.MAX_GUIDANCE_SCALE, names)
        set_field(self, "guidance_scale", guidance)
        images = limits.check_integer(self.num_images, "num_images", 1, limits.MAX_IMAGES, names)
        set_field(self, "num_images", images)
        set_field(self, "seed", limits.check_seed(self.seed, self.num_images, names))
        set_field(self, "sampler", sampler_key(self.sampler))
        if self.width is not None and self.height is not None:
            width, height = check_size(self.width, self.height, names)
            set_field(self, "width", width)
            set_field(self, "height", height)
        elif (self.width is None) != (self.height is None):
            raise Sq2imgError("`width` and `height` go together: give both, or neither for the control images' size")
        if self.init_image is None:
            if self.strength is not None:
                raise Sq2imgError("`strength` needs an `init_image` to start from")
        else:
            strength = DEFAULT_STRENGTH if self.strength is None else self.strength
            set_field(self, "strength", check_strength(strength, self.steps, names))

    @property
    def style_name(self) -> str | None:
        """The style's name (what records and jobs keep), or None."""
        return getattr(self.style, "name", self.style)

    def replace(self, **changes: Any) -> "SamplingOptions":
        """A copy with ``changes`` applied (and checked)."""
        return dataclasses.replace(self, **changes)

    def to_record(self) -> dict:
        """The options as an image record's ``options`` holds them (beside each image's ``seed`` and
        ``image_index``); needs ``width`` and ``height``."""
        if self.width is None or self.height is None:
            raise Sq2imgError("`width` and `height` are needed to record the options")
        return {
            "prompt": self.prompt,
            "negative_prompt": self.negative_prompt,
            "style": self.style_name,
            "steps": self.steps,
            "guidance_scale": self.guidance_scale,
            "width": self.width,
            "height": self.height,
            "base_seed": self.seed,
            "num_images": self.num_images,
            "sampler": sampler_name(self.sampler),
            **({"strength": self.strength} if self.init_image is not None else {}),
        }

    @classmethod
    def from_record(cls, options: dict, init_image: Any = None) -> "SamplingOptions":
        """The request's options from a record's ``options`` (inverse of :meth:`to_record`).

        A record holds its init image's hashes only: pass the image as ``init_image`` for an
        img2img record (one with a ``strength``).
        """
        if "strength" in options and init_image is None:
            raise Sq2imgError("the record was made from an init image (img2img); pass it as `init_image`")
        return cls(
            prompt=options.get("prompt") or "",
            negative_prompt=options.get("negative_prompt") or "",
            style=options.get("style"),
            steps=options["steps"],
            guidance_scale=options["guidance_scale"],
            sampler=options.get("sampler"),  # type: ignore[arg-type]  # None: the default, filled in when checked
            seed=options.get("base_seed", options.get("seed")),  # type: ignore[arg-type]  # None: the default, filled in when checked
            width=options.get("width"),
            height=options.get("height"),
            num_images=options.get("num_images", 1),
            init_image=init_image,
            strength=options.get("strength") if init_image is not None else None,
        )


SAMPLING_FIELDS = tuple(f.name for f in dataclasses.fields(SamplingOptions))
"""The keyword options of :meth:`Generator.generate` that are :class:`SamplingOptions` fields."""
UNIT_KEYWORDS = ("controlnet_scale", "control_start", "control_end")
"""The keyword options of :meth:`Generator.generate` that make its :class:`ControlUnit` s (:func:`units_for`)."""


def _known_keys(cls: type, record: Any, what: str) -> dict:
    """``record`` as keyword arguments of ``cls``, refusing what is not a JSON object or names no field."""
    if not isinstance(record, dict):
        raise Sq2imgError(f"a {what} is a JSON object, got {type(record).__name__}")
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(record) - set(known))
    if unknown:
        raise Sq2imgError(f"{what}: unknown key {unknown[0]!r}; known keys: {', '.join(known)}")
    return dict(record)


# -- pipeline arguments --------------------------------------------------------------------------
def pipeline_arguments(
    embeddings: dict, seed: int, sampling: "SamplingOptions", units: Sequence, bar: Any = None
) -> dict:
    """Keyword arguments shared by every ControlNet pipeline call (text-to-image and inpainting).

    ``embeddings`` are the prompts' (:func:`sq2img.generation.prompts.prompt_embeddings`:
    ``prompt_embeds`` and the rest), ``sampling`` the request (steps, guidance, size resolved),
    ``units`` its :class:`ControlUnit` s (scale and guidance window each): one unit gives scalars, several
    give lists in unit order (diffusers' multi-ControlNet call). The seed drives a CPU
    ``torch.Generator`` so pixels repeat across devices' runs of the same model; ``bar`` (tqdm)
    advances once per denoising step.
    """
    import torch

    def advance(pipeline, step, timestep, tensors):
        if bar is not None:
            bar.update(1)
        return tensors

    return {
        **embeddings,
        "width": sampling.width,
        "height": sampling.height,
        "num_inference_steps": sampling.steps,
        "guidance_scale": sampling.guidance_scale,
        **unit_arguments(units),
        "generator": torch.Generator(device="cpu").manual_seed(seed),
        "callback_on_step_end": advance,
    }


def unit_arguments(units: Sequence) -> dict:
    """``controlnet_conditioning_scale`` and the guidance window: scalars for one unit, lists for several."""
    values = {
        "controlnet_conditioning_scale": [unit.scale for unit in units],
        "control_guidance_start": [unit.start for unit in units],
        "control_guidance_end": [unit.end for unit in units],
    }
    return {key: value[0] if len(units) == 1 else value for key, value in values.items()}


def by_unit(value: Any, conditions: Sequence[str], what: str, broadcast: bool) -> list:
    """``value`` as a list in unit order, from a dict by condition, a list in order, or one value.

    One value is used for every unit when ``broadcast`` (a scale), else only when there is one
    unit (a control image). ``what`` is the parameter's name, for errors.
    """
    if isinstance(value, dict):
        unknown = sorted(set(value) - set(conditions))
        missing = [name for name in conditions if name not in value]
        if unknown or missing:
            wrong = f"names {unknown[0]!r}, not" if unknown else f"has nothing for {missing[0]!r}, one"
            raise Sq2imgError(f"`{what}` {wrong} of this generator's conditions ({', '.join(conditions)})")
        return [value[name] for name in conditions]
    if isinstance(value, (list, tuple)):
        if len(value) != len(conditions):
            raise Sq2imgError(f"`{what}` has {len(value)} entries for {len(conditions)} ControlNets")
        return list(value)
    if not broadcast and len(conditions) != 1:
        raise Sq2imgError(
            f"`{what}` is one value for {len(conditions)} ControlNets ({', '.join(conditions)});"
            " give a dict by condition or a list in that order"
        )
    return [value] * len(conditions)
