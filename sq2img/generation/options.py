"""Generation options: defaults, sizes and their checks, control images, and the arguments every
ControlNet pipeline call shares (text-to-image, inpainting, img2img).
"""

from typing import Any

from .. import limits
from ..errors import Sq2imgError

# Generation options and their defaults (the CLI's defaults too).
DEFAULTS: dict[str, Any] = {
    "steps": 30,
    "guidance_scale": 7.5,
    "controlnet_scale": 1.0,
    "control_start": 0.0,
    "control_end": 1.0,
    "num_images": 1,
}


# -- sizes and options ----------------------------------------------------------------------------
def round_size(width, height, multiple=8):
    """``(width, height)`` rounded to the nearest multiple of ``multiple`` (at least one multiple)."""
    return tuple(max(multiple, int(round(v / multiple)) * multiple) for v in (width, height))


def check_size(width, height):
    """``(width, height)`` as ints: positive multiples of 8 (what the VAE needs) within :mod:`sq2img.limits`."""
    if isinstance(width, int) and isinstance(height, int) and (width <= 0 or height <= 0 or width % 8 or height % 8):
        fixed = "x".join(str(v) for v in round_size(max(width, 8), max(height, 8)))
        raise Sq2imgError(f"image size {width}x{height} must be positive multiples of 8; use e.g. --size {fixed}")
    return limits.check_size(width, height)


def check_options(steps, guidance_scale, controlnet_scale, control_start, control_end, num_images, names=None):
    """The options as checked ints and floats (a dict); :class:`Sq2imgError` naming the parameter (or
    its entry in ``names``, e.g. a CLI flag) for values outside :mod:`sq2img.limits`.

    ``controlnet_scale`` is one scale, or one per ControlNet: a list, or a dict by condition (its
    entries named ``controlnet_scale['seg']``); it is returned in the same form.
    """
    per_unit = isinstance(controlnet_scale, (dict, list, tuple))
    checked = limits.check_generation(  # one scale for all units here; per-unit scales are checked below
        steps,
        guidance_scale,
        1.0 if per_unit else controlnet_scale,
        control_start,
        control_end,
        num_images,
        names=names,
    )
    if per_unit:
        keys = controlnet_scale if isinstance(controlnet_scale, dict) else range(len(controlnet_scale))
        scales = {
            key: limits.check_number(
                controlnet_scale[key], f"controlnet_scale[{key!r}]", 0.0, limits.MAX_CONTROLNET_SCALE, names
            )
            for key in keys
        }
        checked["controlnet_scale"] = scales if isinstance(controlnet_scale, dict) else list(scales.values())
    return checked


# -- pipeline arguments --------------------------------------------------------------------------
def pipeline_arguments(embeddings, seed, options, units, bar=None):
    """Keyword arguments shared by every ControlNet pipeline call (text-to-image and inpainting).

    ``embeddings`` are the prompts' (:func:`sq2img.generation.prompts.prompt_embeddings`:
    ``prompt_embeds`` and the rest), ``options`` the dict recorded in the metadata (steps, guidance,
    size), ``units`` the
    recorded ControlNet units (scale and guidance window each): one unit gives scalars, several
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
        "width": options["width"],
        "height": options["height"],
        "num_inference_steps": options["steps"],
        "guidance_scale": options["guidance_scale"],
        **unit_arguments(units),
        "generator": torch.Generator(device="cpu").manual_seed(seed),
        "callback_on_step_end": advance,
    }


def unit_arguments(units):
    """``controlnet_conditioning_scale`` and the guidance window: scalars for one unit, lists for several."""
    values = {
        "controlnet_conditioning_scale": [unit["scale"] for unit in units],
        "control_guidance_start": [unit["start"] for unit in units],
        "control_guidance_end": [unit["end"] for unit in units],
    }
    return {key: value[0] if len(units) == 1 else value for key, value in values.items()}


def by_unit(value, conditions, what, broadcast):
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
