"""The :class:`Generator`: one ControlNet + Stable Diffusion pipeline, loaded once, many images.

It loads ``StableDiffusionControlNetPipeline`` (or the SDXL one when the base model's own config
says SDXL), moves it to the device once and reuses it for every control image; each call picks its
sampler (:mod:`.samplers`, UniPC by default) and encodes its prompts once, of any length and with
A1111 weights (:mod:`.prompts`). Each image carries its metadata in ``image.info``
(:mod:`sq2img.metadata`). A call is text-to-image, or inpainting when given an
:class:`~sq2img.generation.inpainting.Inpainting`.
"""

import os
from contextlib import nullcontext
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from .. import __version__, limits
from ..devices import resolve_device, resolve_dtype
from ..errors import Sq2imgError
from ..metadata import attach_metadata, image_sha256, open_image, scene_metadata
from . import models
from .inpainting import inpaint_pipeline
from .regional import RegionalPrompts

# Generation options and their defaults (the CLI's defaults too).
DEFAULTS = {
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


# -- control images and pipeline arguments ------------------------------------------------------
def as_control_image(control):
    """An RGB ``PIL.Image`` from a PIL image, a path, or a (H, W) / (H, W, 3) uint8 array."""
    from PIL import Image

    if isinstance(control, (str, Path)):
        try:
            with open_image(control, "control image") as opened:
                return opened.convert("RGB")
        except (OSError, ValueError) as exc:
            raise Sq2imgError(f"{control}: cannot read control image ({exc})") from None
    if isinstance(control, Image.Image):
        return control.convert("RGB")
    array = np.asarray(control)
    if array.dtype != np.uint8 or array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] != 3):
        raise Sq2imgError(f"control image must be (H, W) or (H, W, 3) uint8, got {array.shape} {array.dtype}")
    return Image.fromarray(array).convert("RGB")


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


def _progress_bar(total, disable):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="generating", unit="step", disable=disable, leave=False)


@dataclass
class ImageCall:
    """One image's pipeline call, checked and not yet run (:meth:`Generator.image_calls`)."""

    control: object  # PIL.Image, or a list of them in unit order
    prompt: str  # styled
    negative_prompt: str
    seed: int
    options: dict  # as recorded: steps, guidance_scale, width, height, ...
    units: list  # as recorded: scale, start, end, ... of each ControlNet unit
    regional: object  # context for the call (per-object prompts)
    inpaint: tuple | None  # (previous image, mask)
    record: dict  # the image's metadata
    label: str  # "image i/n", for the progress bar
    batchable: bool  # no per-object prompts, no inpainting, not SDXL with several ControlNets (diffusers)
    embeddings: dict  # prompt_embeds and the rest (:mod:`.prompts`), shared by one request's calls
    sampler: str  # a :data:`.samplers.SAMPLERS` key

    def batch_key(self):
        """Calls with one key can share a pipeline call: everything but prompts, seed and control images."""
        if not self.batchable:
            return None
        shared = sorted((key, value) for key, value in self.options.items() if key not in PER_REQUEST_OPTIONS)
        units = [(unit["condition"], unit["scale"], unit["start"], unit["end"]) for unit in self.units]
        tokens = self.embeddings["prompt_embeds"].shape[1]  # prompts of another chunk count: another call
        return repr((shared, units, tokens))


PER_REQUEST_OPTIONS = ("prompt", "negative_prompt", "style", "base_seed", "num_images")


def _batches(calls, batch_size):
    """Consecutive runs of calls with one batch key, at most ``batch_size`` each (unbatchable ones alone)."""
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise Sq2imgError(f"`batch_size` must be a whole number of at least 1, got {batch_size!r}")
    group = []
    for call in calls:
        key = call.batch_key()
        if group and (key is None or key != group[0].batch_key() or len(group) == batch_size):
            yield group
            group = []
        group.append(call)
    if group:
        yield group


# -- the generator -------------------------------------------------------------------------------
class Generator:
    """A ControlNet + Stable Diffusion pipeline, loaded once and reused for every image.

    Parameters
    ----------
    model : str or path, optional
        Base model: hub id, local diffusers folder or single-file ``.safetensors`` checkpoint
        (:mod:`~sq2img.generation.checkpoints`). Default ``$SQ2IMG_MODEL``, else
        ``stable-diffusion-v1-5/stable-diffusion-v1-5``. An SDXL base (from its own config) selects
        ``StableDiffusionXLControlNetPipeline``.
    controlnets : str, path, or dict of str to (str, path or None), optional
        The ControlNet units: a dict from condition name (``depth``, ``seg``, ``normal``, see
        :mod:`sq2img.conditions`) to a hub id, folder or single file, None for the ControlNet saved
        in the model folder at that unit's position (a saved ControlNet pipeline), else the family's
        default (:data:`~sq2img.generation.models.DEFAULT_CONTROLNETS`); the dict's order is the units'.
        A single id or folder is the depth ControlNet; None is depth with its default
        (``$SQ2IMG_CONTROLNET``, else ``lllyasviel/control_v11f1p_sd15_depth``, for SDXL
        ``diffusers/controlnet-depth-sdxl-1.0``). Several units run through diffusers'
        ``MultiControlNetModel``.
    device : {"auto", "cuda", "mps", "cpu"}
    dtype : {"auto", "fp16", "bf16", "fp32"}
        ``auto``: fp16 on GPUs, fp32 on the CPU. In fp16, folders and hub repositories that have
        fp16 weight files (``variant="fp16"``) load those.
    cpu_offload : bool
        Keep models on the CPU and move each to the GPU while it runs (less GPU memory, slower).
    offline : bool or None
        Never download; None follows ``HF_HUB_OFFLINE``.
    progress : bool
        Show a tqdm bar over denoising steps when :meth:`generate` is not given one.
    record_paths : bool
        Record local model folders (and scene files) in image metadata by absolute path; by default
        only their names and hashes are recorded, so shared images do not reveal local paths.
    loras : sequence, optional
        LoRA adapters on the base model, each ``PATH_OR_ID[:WEIGHT]``, ``(source, weight)`` or a
        :class:`~sq2img.generation.lora.Lora` (needs peft).
    model_config, controlnet_config : str or path, optional
        For a single-file base model / single-file ControlNets: the diffusers folder or hub id
        whose configs describe the file (default: inferred from its tensors, e.g.
        ``stable-diffusion-v1-5/stable-diffusion-v1-5``, which must then be in the cache offline).

    Raises
    ------
    Sq2imgError
        When a model cannot be found or downloaded, a ControlNet does not fit the base, a
        condition has no default ControlNet for the base's family, or the device/dtype is
        unavailable.
    """

    def __init__(
        self,
        model=None,
        controlnets=None,
        device="auto",
        dtype="auto",
        cpu_offload=False,
        offline=None,
        progress=True,
        record_paths=False,
        loras=None,
        model_config=None,
        controlnet_config=None,
    ):
        from .lora import as_loras, load_loras

        self.model = models.base_model(model)
        self.device = resolve_device(device)
        self.dtype, torch_dtype = resolve_dtype(dtype, self.device)
        if cpu_offload and self.device == "cpu":
            raise Sq2imgError(
                "`cpu_offload` moves models to a GPU while they run; it needs `device` cuda (or auto on a GPU)"
            )
        self.cpu_offload = bool(cpu_offload)
        self.offline = models.is_offline(offline)
        self.progress = progress
        self.record_paths = bool(record_paths)
        self.model_config, self.controlnet_config = model_config, controlnet_config
        loras = as_loras(loras)
        self.family, self.controlnets, _ = models.resolve_controlnets(
            self.model, controlnets, self.offline, model_config, controlnet_config
        )
        self.pipeline = models.load_pipeline(
            self.model,
            self.family,
            self.controlnets,
            torch_dtype,
            self.offline,
            progress,
            model_config,
            controlnet_config,
        )
        self.loras = load_loras(self.pipeline, loras, self.offline)
        self.scheduler_config = self.pipeline.scheduler.config  # what each call's sampler is built from
        if self.cpu_offload:
            self.pipeline.enable_model_cpu_offload(device=self.device)
        else:
            self.pipeline.to(self.device)

    @property
    def conditions(self):
        """The conditions of the ControlNet units, in unit order (tuple of str)."""
        return tuple(self.controlnets)

    @cached_property
    def inpainting_pipeline(self):
        """The ControlNet inpainting pipeline over this generator's components (built on first use)."""
        return inpaint_pipeline(self.pipeline)

    @property
    def info(self):
        """What metadata records about the base model: hub id, or folder name with its config's SHA-256
        (a single file: its own SHA-256 and config source; absolute paths with ``record_paths``),
        revision, pipeline, device, dtype, and the LoRAs (:func:`~sq2img.generation.lora.lora_record`)."""
        from .checkpoints import is_checkpoint_file
        from .lora import lora_record

        single_file = is_checkpoint_file(self.model)
        return {
            "model": models.model_record(self.model, self.record_paths),
            "model_config_sha256": None if single_file else models.local_sha256(self.model, "model_index.json"),
            "model_revision": models.hub_revision(self.model, "model_index.json"),
            **(
                self._single_file_record(self.model, self.model_config, "model", prefix="model_") if single_file else {}
            ),
            "family": self.family,
            "pipeline": type(self.pipeline).__name__,
            "scheduler": type(self.pipeline.scheduler).__name__,
            "device": self.device,
            "dtype": self.dtype,
            **(
                {"loras": [lora_record(lora, file, self.record_paths) for lora, file in self.loras]}
                if self.loras
                else {}
            ),
        }

    def _single_file_record(self, name, config, role, condition=None, prefix=""):
        """``{prefix + "sha256": the file's SHA-256, prefix + "config": its config source}`` for a single file."""
        source = models.config_source(name, config, role, condition)
        return {
            f"{prefix}sha256": models.local_sha256(name, None),
            f"{prefix}config": models.model_record(source, self.record_paths),
        }

    def units(self, controls, scales, control_start, control_end):
        """The metadata record of each ControlNet unit: condition, model, revision, scale, window, control hash
        (a single-file ControlNet: its SHA-256 and config source too)."""
        from .checkpoints import is_checkpoint_file

        return [
            {
                "condition": condition,
                "model": models.model_record(controlnet, self.record_paths),
                "config_sha256": None
                if is_checkpoint_file(controlnet)
                else models.local_sha256(controlnet, "config.json"),
                "revision": models.hub_revision(controlnet, "config.json"),
                **(
                    self._single_file_record(controlnet, self.controlnet_config, "controlnet", condition)
                    if is_checkpoint_file(controlnet)
                    else {}
                ),
                "scale": float(scale),
                "start": float(control_start),
                "end": float(control_end),
                "control_sha256": image_sha256(control),
            }
            for (condition, controlnet), control, scale in zip(self.controlnets.items(), controls, scales, strict=True)
        ]

    def generate(self, control_image, prompt, negative_prompt="", *, progress=None, **options):
        """Generate images guided by control images, one per ControlNet unit.

        Parameters
        ----------
        control_image : PIL.Image, path, (H, W, 3) uint8 array, or a dict or list of them
            The control image of each unit (see :mod:`sq2img.conditions`): a dict by condition, a
            list in unit order, or one image when there is one unit. All of one size.
        prompt, negative_prompt : str
            Of any length (chunks of 75 tokens) with A1111 weights, ``(word:1.2)``, ``(word)``,
            ``[word]`` (:mod:`sq2img.generation.prompts`).
        style : str or Style, optional
            A preset from ``prompts/`` applied to the prompt pair (see :mod:`sq2img.styles`).
        seed : int
            Image ``i`` uses seed ``seed + i`` (a CPU ``torch.Generator``), recorded in its metadata.
        steps, guidance_scale
            Denoising steps and classifier-free guidance.
        controlnet_scale : float, or a dict by condition or list of floats
            ControlNet strength: one for every unit, or one per unit.
        control_start, control_end : float
            The fraction of the steps (start, end in [0, 1]) during which the ControlNets act.
        width, height : int, optional
            Output size, multiples of 8; default the control images' size rounded to a multiple of 8.
        num_images : int
        progress : tqdm, optional
            A bar to advance by one per denoising step (the CLI shares one across cameras).
        extra_metadata : dict, optional
            Merged into each image's ``sq2img`` record (scene, camera, files).
        inpaint : Inpainting, optional
            Redraw a region of previous images (image ``i`` of ``inpaint.images`` for image ``i``)
            with the inpainting pipeline instead of drawing new ones; the record's
            ``model.pipeline`` names that pipeline.
        regions : RegionalPrompts, optional
            Per-object prompts, each applied inside its region only, the (styled) global prompt
            elsewhere (:mod:`sq2img.generation.regional`); recorded under ``regions``.
        sampler : str, optional
            An A1111 sampler name (:data:`sq2img.generation.samplers.SAMPLERS`: ``unipc``, ``dpm++ 2m``,
            ``dpm++ 2m karras``, ``euler``, ``euler a``, ``ddim``, ``lcm``); default UniPC. Recorded
            as ``options.sampler`` and in the infotext's ``Sampler:``.

        Returns
        -------
        list of PIL.Image
            RGB images of ``width`` x ``height``; ``image.info`` holds their metadata, with one
            entry per unit in its ``controlnets`` list.
        """
        return self.draw_calls(self.image_calls(control_image, prompt, negative_prompt, **options), progress)

    def image_calls(
        self,
        control_image,
        prompt,
        negative_prompt="",
        *,
        style=None,
        seed=0,
        steps=DEFAULTS["steps"],
        guidance_scale=DEFAULTS["guidance_scale"],
        controlnet_scale=DEFAULTS["controlnet_scale"],
        control_start=DEFAULTS["control_start"],
        control_end=DEFAULTS["control_end"],
        width=None,
        height=None,
        num_images=DEFAULTS["num_images"],
        extra_metadata=None,
        inpaint=None,
        regions=None,
        sampler=None,
    ):
        """The checked pipeline calls of :meth:`generate` (same parameters), one :class:`ImageCall` per
        image, for :meth:`draw_calls` to run (several requests' calls can run batched)."""
        from ..styles import Style, get_style
        from .samplers import sampler_key, sampler_name, scheduler_for

        sampler = sampler_key(sampler)
        controls = [
            as_control_image(image) for image in by_unit(control_image, self.conditions, "control_image", False)
        ]
        if len({control.size for control in controls}) > 1:
            sizes = ", ".join(
                f"{name} {c.size[0]}x{c.size[1]}" for name, c in zip(self.conditions, controls, strict=True)
            )
            raise Sq2imgError(f"control images differ in size ({sizes}); render them from one camera")
        scales = by_unit(controlnet_scale, self.conditions, "controlnet_scale", True)
        if width is None or height is None:
            width, height = round_size(*controls[0].size)
        width, height = check_size(width, height)
        by_condition = dict(zip(self.conditions, scales, strict=True))
        checked = check_options(steps, guidance_scale, by_condition, control_start, control_end, num_images)
        seed = limits.check_seed(seed, checked["num_images"])
        steps, num_images, guidance_scale = checked["steps"], checked["num_images"], checked["guidance_scale"]
        scales = list(checked["controlnet_scale"].values())
        control_start, control_end = checked["control_start"], checked["control_end"]
        if inpaint is not None:
            inpaint.check(int(num_images))
        if regions is not None:
            regions.check(int(width), int(height))
        user_prompt, user_negative = prompt or "", negative_prompt or ""
        if style is not None:
            style = style if isinstance(style, Style) else get_style(style)
            prompt, negative_prompt = style.apply(user_prompt, user_negative)
        options = {
            "prompt": user_prompt,
            "negative_prompt": user_negative,
            "style": style.name if style is not None else None,
            "steps": int(steps),
            "guidance_scale": float(guidance_scale),
            "width": int(width),
            "height": int(height),
            "base_seed": int(seed),
            "num_images": int(num_images),
            "sampler": sampler_name(sampler),
        }
        units = self.units(controls, scales, control_start, control_end)
        control = controls[0] if len(controls) == 1 else controls
        info, mask = self.info, None
        if inpaint is not None:
            info["pipeline"] = type(self.inpainting_pipeline).__name__
            mask = inpaint.mask(self.inpainting_pipeline.vae_scale_factor)
        embeddings, regional = self._prompts(prompt, negative_prompt, regions, options)
        info["scheduler"] = type(scheduler_for(sampler, self.scheduler_config)).__name__
        records = [
            {
                "version": __version__,
                "prompt": prompt,
                "negative_prompt": negative_prompt or "",
                "options": {**options, "seed": int(seed) + index, "image_index": index},
                "model": info,
                "controlnets": units,
                **({"regions": regions.record()} if regions is not None else {}),
                **({"region_map_sha256": image_sha256(regions.image())} if regions is not None else {}),
                **(extra_metadata or {}),
            }
            for index in range(int(num_images))
        ]
        return [
            ImageCall(
                control,
                prompt,
                negative_prompt,
                int(seed) + index,
                options,
                units,
                regional,
                inpaint and (inpaint.images[index], mask),
                record,
                f"image {index + 1}/{num_images}",
                regions is None and inpaint is None and (self.family != "sdxl" or len(units) == 1),
                embeddings,
                sampler,
            )
            for index, record in enumerate(records)
        ]

    def draw_calls(self, calls, progress=None, batch_size=1):
        """Run :meth:`image_calls`' calls in order; their images, with metadata attached.

        Up to ``batch_size`` consecutive calls that differ only in prompts, seed and control images
        (no per-object prompts, no inpainting; for SDXL one ControlNet, as diffusers' SDXL pipeline
        takes a batch of one image per unit only) share one denoising loop, each image from its own
        seed's noise (:meth:`_draw_batch`: SD images equal one-at-a-time calls on the CPU; SDXL's
        batched VAE decode can move a few pixel values by one). A batched image records ``batch``
        (its loop's size and its place in it). ``progress`` as for :meth:`generate`.
        """
        from .samplers import scheduler_for

        total = sum(call.options["steps"] for call in calls)
        bar = progress if progress is not None else _progress_bar(total, not self.progress)
        images = []
        try:
            for group in _batches(calls, batch_size):
                first = group[0]
                bar.set_postfix_str(f"{len(group)} images" if len(group) > 1 else first.label, refresh=False)
                arguments = [pipeline_arguments(c.embeddings, c.seed, c.options, c.units, bar) for c in group]
                drawing = self.inpainting_pipeline if first.inpaint else self.pipeline
                drawing.scheduler = scheduler_for(first.sampler, self.scheduler_config)  # fresh: schedulers keep state
                if len(group) == 1:
                    with first.regional():
                        drawn = [self.draw(first.control, arguments[0], first.inpaint)]
                else:
                    drawn = self._draw_batch(group, arguments, bar)
                for index, (image, call) in enumerate(zip(drawn, group, strict=True)):
                    batch = {"batch": {"images": len(group), "index": index}} if len(group) > 1 else {}
                    images.append(attach_metadata(image, {**call.record, **batch}))
        finally:
            if progress is None:
                bar.close()
        return images

    def _draw_batch(self, group, arguments, bar):
        """One denoising loop for several compatible calls (seeds, prompts and control images as lists).

        Each prompt is encoded alone and (SD 1.x/2.x) each image decoded alone, as in its own call:
        a batched text-encoder or VAE pass changes float sums in the last bits, the batched UNet and
        ControlNets (on the CPU, measured) do not, so the images equal one-at-a-time calls.
        """

        def advance(pipeline, step, timestep, tensors):
            bar.update(len(group))
            return tensors

        import torch

        embedded = [key for key in arguments[0] if key.endswith("prompt_embeds")]
        batched = {
            **{key: value for key, value in arguments[0].items() if key not in embedded},
            **{key: torch.cat([a[key] for a in arguments]) for key in embedded},  # each prompt encoded alone
            "generator": [a["generator"] for a in arguments],
            "callback_on_step_end": advance,
        }
        # one image per call; several ControlNets: a list per call, in unit order (diffusers' nested lists)
        controls = [call.control for call in group]
        if self.family == "sdxl":  # its decode (VAE upcasting, latent statistics) stays diffusers' own
            return self.pipeline(image=controls, **batched).images
        latents = self.pipeline(image=controls, output_type="latent", **batched).images
        return [self._decode(latent[None]) for latent in latents]

    def _decode(self, latents):
        """One image from its latents, as the SD ControlNet pipeline decodes (VAE, safety checker if any)."""
        import torch

        pipeline = self.pipeline
        with torch.no_grad():
            image = pipeline.vae.decode(latents / pipeline.vae.config.scaling_factor, return_dict=False)[0]
            image, flagged = pipeline.run_safety_checker(image, pipeline._execution_device, latents.dtype)
        denormalize = [True] * image.shape[0] if flagged is None else [not nsfw for nsfw in flagged]
        return pipeline.image_processor.postprocess(image, output_type="pil", do_denormalize=denormalize)[0]

    def _prompts(self, prompt, negative_prompt, regions, options):
        """The prompts' embeddings (encoded once per request) and a context for each pipeline call.

        Without ``regions`` the context does nothing; with them the embeddings are the global and
        regional prompts' concatenated, and the context installs masked cross-attention.
        """
        if regions is None:
            from .prompts import prompt_embeddings

            return prompt_embeddings(self.pipeline, self.family, [prompt], negative_prompt)[0], nullcontext
        from .regional import regional_attention, regional_embeddings

        embeddings, tokens = regional_embeddings(self.pipeline, self.family, prompt, negative_prompt, regions)
        scale = self.pipeline.vae_scale_factor
        latent = (options["height"] // scale, options["width"] // scale)
        segments = regions.query_segments(*latent, self.pipeline._execution_device)
        return embeddings, lambda: regional_attention(self.pipeline, segments, tokens)

    def draw(self, control, arguments, inpaint=None):
        """One pipeline call: text-to-image, or with ``inpaint = (previous, mask)`` the inpainting call.

        ``control`` is one image (one unit) or a list (several); ``arguments`` come from
        :func:`pipeline_arguments`. Inpainting runs at full strength, so the masked region is drawn
        from the seed's noise like a new image. Returns a PIL image.
        """
        if inpaint is None:
            return self.pipeline(image=control, **arguments).images[0]
        previous, mask = inpaint
        return self.inpainting_pipeline(
            image=previous, mask_image=mask, control_image=control, strength=1.0, **arguments
        ).images[0]

    def generate_scene(
        self,
        scene,
        camera,
        prompt=None,
        negative_prompt=None,
        *,
        seed=None,
        renderer=None,
        encoding="disparity",
        scene_file=None,
        camera_name=None,
        **options,
    ):
        """Render ``scene`` from ``camera`` into the units' control images, then :meth:`generate` from them.

        ``prompt``, ``negative_prompt`` and ``seed`` default to the scene's own (seed 0 when unset);
        the size defaults to the camera's rounded to a multiple of 8, and the conditions are
        rendered at that size (``encoding`` is the depth's). ``renderer`` (a
        :class:`sq2img.render.Renderer`) is created when not given. Returns the images, whose
        metadata also records the scene hash and the camera. Objects with a ``prompt`` get it inside
        their instance masks (:class:`~sq2img.generation.regional.RegionalPrompts`).
        """
        from ..render import Renderer

        prompt = prompt if prompt is not None else scene.prompt
        if not prompt:
            raise Sq2imgError('no prompt: pass `prompt` or set "prompt" in the scene file')
        negative_prompt = negative_prompt if negative_prompt is not None else (scene.negative_prompt or "")
        seed = seed if seed is not None else (scene.seed if scene.seed is not None else 0)
        width, height = options.pop("width", None), options.pop("height", None)
        if width is None or height is None:
            width, height = round_size(camera.width, camera.height)
        camera = camera.with_size(width, height)
        renderer = renderer or Renderer()
        _, controls, extra, regions = render_controls(
            scene, camera, camera_name, scene_file, renderer, self.conditions, encoding, record_paths=self.record_paths
        )
        extra.update(options.pop("extra_metadata", None) or {})
        size = {"width": width, "height": height}
        return self.generate(
            controls, prompt, negative_prompt, seed=seed, **size, extra_metadata=extra, regions=regions, **options
        )


def render_controls(
    scene, camera, camera_name, scene_file, renderer, conditions, encoding="disparity", seg_map=None, **options
):
    """Render one view into what generating it needs: ``(result, controls, extra, regions)``.

    The one place a view becomes control images (``{condition: PIL.Image}``, :func:`condition_images`),
    the scene/camera/render part of the images' metadata and the per-object prompt regions
    (:class:`RegionalPrompts` or None); :meth:`Generator.generate_scene`, the view runner
    (:mod:`sq2img.views`), edit steps and ``reproduce`` go through it. ``options``: ``record_paths``
    (metadata) and ``preview`` (:meth:`sq2img.render.Renderer.render`).
    """
    result = renderer.render(scene, camera, preview=options.get("preview", True))
    controls = condition_images(result, tuple(conditions), encoding, seg_map)
    record_paths = options.get("record_paths", False)
    extra = scene_metadata(scene, camera, camera_name, scene_file, renderer.backend, encoding, record_paths)
    return result, controls, extra, RegionalPrompts.from_render(scene, result)


def condition_images(result, conditions, encoding="disparity", seg_map=None):
    """``{condition: PIL.Image}`` of a render result for each of ``conditions`` (:mod:`sq2img.conditions`).

    ``encoding`` is the depth condition's, ``seg_map`` the seg condition's label table (None: the
    built-in one); each condition gets the options it takes.
    """
    from ..conditions import condition_image, get_condition

    given = {"encoding": encoding, "seg_map": seg_map}
    images = {}
    for name in conditions:
        accepted = get_condition(name).options
        options = {key: value for key, value in given.items() if key in accepted and value is not None}
        images[name] = condition_image(result, name, **options)
    return images


# -- one pipeline per process --------------------------------------------------------------------
_SHARED = {}


def load_generator(
    model=None,
    controlnets=None,
    device="auto",
    dtype="auto",
    cpu_offload=False,
    offline=None,
    progress=True,
    record_paths=False,
    loras=None,
    model_config=None,
    controlnet_config=None,
):
    """A :class:`Generator` shared within the process: the same arguments return the same object.

    The CLI, ``reproduce`` and ``edit`` go through here, so a process loads the weights once. Only
    the latest generator is kept, so switching models frees the previous one.
    """
    from .lora import as_loras

    choices = models.controlnet_choices(controlnets)
    loras = as_loras(loras)
    key = (
        models.model_record(models.base_model(model)),
        tuple((condition, models.model_record(choice or "")) for condition, choice in choices.items()),
        os.environ.get(models.CONTROLNET_ENV),
        resolve_device(device),
        resolve_dtype(dtype, resolve_device(device))[0],
        bool(cpu_offload),
        models.is_offline(offline),
        tuple((models.model_record(lora.source), lora.weight) for lora in loras),
        tuple(models.model_record(config) if config else None for config in (model_config, controlnet_config)),
    )
    generator = _SHARED.get(key)
    if generator is None:
        _SHARED.clear()
        generator = Generator(
            model,
            choices,
            device,
            dtype,
            cpu_offload,
            offline,
            progress,
            loras=loras,
            model_config=model_config,
            controlnet_config=controlnet_config,
        )
        _SHARED[key] = generator
    generator.progress = progress
    generator.record_paths = bool(record_paths)
    return generator


def clear_generators():
    """Forget the shared generator (frees its memory once no one else holds it)."""
    _SHARED.clear()
