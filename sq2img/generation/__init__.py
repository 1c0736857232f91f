"""Image generation: ControlNet + Stable Diffusion (diffusers) driven by rendered control images.

- :mod:`.models`: locating models (hub ids, folders), the base's family, loading the pipeline;
- :mod:`.options`: the options as checked values (:class:`ModelSpec`, :class:`ControlUnit`,
  :class:`SamplingOptions`), the pipeline calls' arguments;
- :mod:`.controls`: a view rendered into control images (:func:`render_controls`);
- :mod:`.generator`: the :class:`Generator` (one pipeline per process, :func:`load_generator`);
- :mod:`.inpainting`: the ControlNet inpainting pipeline over the same components;
- :mod:`.img2img`: the ControlNet img2img pipeline over them too, and the :class:`InitImage`;

>>> generator = load_generator(device="cuda")
>>> (image,) = generator.generate(control_image, "a living room", seed=1)
"""

from ..render.outputs import control_file_name, region_map_name
from .controls import as_control_image, condition_images, render_controls
from .generator import Generator, clear_generators, load_generator
from .hub import hub_cache_folder, hub_revision
from .img2img import DEFAULT_STRENGTH, InitImage, img2img_pipeline
from .inpainting import Inpainting, inpaint_pipeline
from .models import (
    CONTROLNET_ENV,
    DEFAULT_CONTROLNET,
    DEFAULT_CONTROLNETS,
    DEFAULT_MODEL,
    DEFAULT_SDXL_CONTROLNET,
    MODEL_ENV,
    default_controlnet,
    model_family,
    resolve_controlnets,
)
from .options import ControlUnit, ModelSpec, SamplingOptions, check_size, round_size, units_for
from .regional import RegionalPrompts

__all__ = [
    "CONTROLNET_ENV",
    "ControlUnit",
    "DEFAULT_CONTROLNET",
    "DEFAULT_CONTROLNETS",
    "DEFAULT_MODEL",
    "DEFAULT_SDXL_CONTROLNET",
    "DEFAULT_STRENGTH",
    "Generator",
    "InitImage",
    "Inpainting",
    "MODEL_ENV",
    "ModelSpec",
    "SamplingOptions",
    "RegionalPrompts",
    "as_control_image",
    "check_size",
    "clear_generators",
    "condition_images",
    "control_file_name",
    "default_controlnet",
    "hub_cache_folder",
    "hub_revision",
    "img2img_pipeline",
    "inpaint_pipeline",
    "load_generator",
    "model_family",
    "region_map_name",
    "resolve_controlnets",
    "render_controls",
    "round_size",
    "units_for",
]
