"""The :class:`Generator`: one ControlNet + Stable Diffusion pipeline, loaded once, many images.

It loads ``StableDiffusionControlNetPipeline`` (or the SDXL one when the base model's own config
says SDXL), moves it to the device once and reuses it for every control image; each call picks its
sampler (:mod:`.samplers`, UniPC by default) and encodes its prompts once, of any length and with
A1111 weights (:mod:`.prompts`). Each image carries its metadata in ``image.info``
(:mod:`sq2img.metadata`). A call is text-to-image, or inpainting when given an
:class:`~sq2img.generation.inpainting.Inpainting`, or image-to-image when given an init
image (:mod:`sq2img.generation.img2img`).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from contextlib import nullcontext
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

from ..devices import resolve_placement
from ..errors import DemoModelWarning, Sq2imgError
from ..limits import denoising_steps
from ..metadata import attach_metadata, image_sha256
from ..record import ImageRecord
from ..render import Renderer
from ..styles import Style, get_style
from ..version import __version__
from . import fingerprints, hub, models
from .checkpoints import is_checkpoint_file
from .controls import as_control_image, render_controls
from .demo_model import DEMO_WARNING, is_demo_model
from .img2img import InitImage, img2img_pipeline
from .inpainting import inpaint_pipeline
from .lora import load_loras, lora_file, lora_record
from .options import (
    SAMPLING_FIELDS,
    UNIT_KEYWORDS,
    ControlUnit,
    ModelSpec,
    SamplingOptions,
    by_unit,
    pipeline_arguments,
    round_size,
    units_for,
)
from .prompts import prompt_embeddings
from .regional import regional_attention, regional_embeddings
from .samplers import scheduler_for

if TYPE_CHECKING:
    from ..camera import Camera
    from ..scene import Scene


def _progress_bar(total, disable):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="generating", unit="step", disable=disable, leave=False)


@dataclass
class ImageCall:
    """One image's pipeline call, checked and not yet run (:meth:`Generator.image_calls`)."""

    control: Any  # PIL.Image, or a list of them in unit order
    prompt: str  # styled
    negative_prompt: str
    seed: int
    sampling: SamplingOptions  # the request's, its size resolved
    units: Sequence  # the request's ControlUnits
    regional: Any  # context for the call (per-object prompts)
    inpaint: tuple | None  # (previous image, mask, strength)
    record: ImageRecord  # the image's metadata
    label: str  # "image i/n", for the progress bar
    batchable: bool  # no per-object prompts, no inpainting, no init image, not SDXL with several ControlNets
    embeddings: dict  # prompt_embeds and the rest (:mod:`.prompts`), shared by one request's calls
    start: tuple | None = None  # img2img: (init image at the output size, strength)

    def batch_key(self) -> str | None:
        """Calls with one key can share a pipeline call: everything but prompts, seed and control images."""
        if not self.batchable:
            return None
        s = self.sampling
        shared = (s.steps, s.guidance_scale, s.width, s.height, s.sampler, s.strength)
        units = [(unit.condition, unit.scale, unit.start, unit.end) for unit in self.units]
        tokens = self.embeddings["prompt_embeds"].shape[1]  # prompts of another chunk count: another call
        return repr((shared, units, tokens))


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
    model : ModelSpec, or its fields
        What to load and where (:class:`~sq2img.generation.options.ModelSpec`); as a shorthand its
        fields, ``model, controlnets, device, dtype, cpu_offload, offline`` by position and the rest
        by name (``Generator(model=..., device="cuda")``). An SDXL base (from its own config)
        selects ``StableDiffusionXLControlNetPipeline``; several units run through diffusers'
        ``MultiControlNetModel``.
    progress : bool
        Show a tqdm bar over denoising steps when :meth:`generate` is not given one.

    Raises
    ------
    Sq2imgError
        When a model cannot be found or downloaded, a ControlNet does not fit the base, a
        condition has no default ControlNet for the base's family, or the device/dtype is
        unavailable.
    """

    def __init__(self, model: ModelSpec | str | None = None, *args: Any, progress: bool = True, **kwargs: Any):
        spec = _model_spec(model, args, kwargs)
        self.spec = spec
        self.model = models.base_model(spec.model)
        self.device, self.dtype, torch_dtype = resolve_placement(spec.device, spec.dtype, spec.cpu_offload)
        self.cpu_offload = spec.cpu_offload
        self.offline = hub.is_offline(spec.offline)
        self.progress = progress
        self.model_config, self.controlnet_config = spec.model_config, spec.controlnet_config
        for lora in spec.loras:  # fetched, or refused, before the (slow) pipeline load
            lora_file(lora, self.offline)
        self.family, self.controlnets, _ = models.resolve_controlnets(
            self.model, spec.controlnets, self.offline, spec.model_config, spec.controlnet_config
        )
        self.pipeline = models.load_pipeline(
            self.model,
            self.family,
            self.controlnets,
            torch_dtype,
            self.offline,
            spec.model_config,
            spec.controlnet_config,
        )
        self.loras = load_loras(self.pipeline, spec.loras, self.offline)
        self.demo = any(is_demo_model(name) for name in (self.model, *self.controlnets.values()))
        self.scheduler_config = self.pipeline.scheduler.config  # what each call's sampler is built from
        if self.cpu_offload:
            self.pipeline.enable_model_cpu_offload(device=self.device)
        else:
            self.pipeline.to(self.device)

    @property
    def record_paths(self) -> bool:
        """Whether metadata records local paths (:attr:`ModelSpec.record_paths`)."""
        return self.spec.record_paths

    @record_paths.setter
    def record_paths(self, value: bool) -> None:
        self.spec = self.spec.replace(record_paths=bool(value))

    @property
    def conditions(self) -> tuple[str, ...]:
        """The conditions of the ControlNet units, in unit order (tuple of str)."""
        return tuple(self.controlnets)

    @cached_property
    def inpainting_pipeline(self) -> Any:
        """The ControlNet inpainting pipeline over this generator's components (built on first use)."""
        return inpaint_pipeline(self.pipeline)

    @cached_property
    def img2img_pipeline(self) -> Any:
        """The ControlNet img2img pipeline over this generator's components (built on first use)."""
        return img2img_pipeline(self.pipeline)

    @cached_property
    def model_hashes(self) -> tuple[str | None, dict[str, str | None]]:
        """A1111's hashes of the models' files: ``(base model hash or None, {condition: ControlNet hash or None})``.

        See :func:`~sq2img.generation.fingerprints.model_hash` and
        :func:`~sq2img.generation.fingerprints.controlnet_hash`;
        computed once (a checkpoint's hash reads the whole file).
        """
        controlnets = {condition: fingerprints.controlnet_hash(name) for condition, name in self.controlnets.items()}
        return fingerprints.model_hash(self.model), controlnets

    @property
    def info(self) -> dict[str, Any]:
        """What metadata records about the base model: hub id, or folder name with its config's SHA-256
        (a single file: its own SHA-256 and config source; absolute paths with ``record_paths``),
        revision, A1111 model hash (single files), pipeline, device, dtype, and the LoRAs
        (:func:`~sq2img.generation.lora.lora_record`)."""
        single_file = is_checkpoint_file(self.model)
        return {
            "model": fingerprints.model_record(self.model, self.record_paths),
            **({"model_hash": self.model_hashes[0]} if self.model_hashes[0] else {}),
            "model_config_sha256": None if single_file else fingerprints.local_sha256(self.model, "model_index.json"),
            "model_revision": hub.hub_revision(self.model, "model_index.json"),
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
            f"{prefix}sha256": fingerprints.local_sha256(name, None),
            f"{prefix}config": fingerprints.model_record(source, self.record_paths),
        }

    def unit_records(self, controls: Sequence, units: Sequence[ControlUnit]) -> list[dict]:
        """The metadata record of each ControlNet unit: condition, model, revision, scale, window, control hash
        (a single-file ControlNet: its SHA-256 and config source too)."""
        return [
            {
                **unit.to_record(),
                "model": fingerprints.model_record(controlnet, self.record_paths),
                "config_sha256": None
                if is_checkpoint_file(controlnet)
                else fingerprints.local_sha256(controlnet, "config.json"),
                "revision": hub.hub_revision(controlnet, "config.json"),
                **({"model_hash": self.model_hashes[1][condition]} if self.model_hashes[1][condition] else {}),
                **(
                    self._single_file_record(controlnet, self.controlnet_config, "controlnet", condition)
                    if is_checkpoint_file(controlnet)
                    else {}
                ),
                "control_sha256": image_sha256(control),
            }
            for (condition, controlnet), control, unit in zip(self.controlnets.items(), controls, units, strict=True)
        ]

    def generate(
        self,
        control_image: Any,
        prompt: str | SamplingOptions | None = None,
        negative_prompt: str = "",
        *,
        units: Sequence[ControlUnit] | None = None,
        progress: Any = None,
        extra_metadata: dict | None = None,
        inpaint: Any = None,
        regions: Any = None,
        **keywords: Any,
    ) -> list:
        """Generate images guided by control images, one per ControlNet unit.

        The request is a :class:`~sq2img.generation.options.SamplingOptions` (as ``prompt``) and the
        units' :class:`~sq2img.generation.options.ControlUnit` s (``units``, default scale 1 over
        all steps), or, as a shorthand, the prompt text and the keywords below, which build those
        (:func:`request`).

        Parameters
        ----------
        control_image : PIL.Image, path, (H, W, 3) uint8 array, or a dict or list of them
            The control image of each unit (see :mod:`sq2img.render.conditions`): a dict by condition, a
            list in unit order, or one image when there is one unit. All of one size.
        prompt : SamplingOptions or str
            The request, or its prompt.
        units : sequence of ControlUnit, optional
            One per ControlNet, in this generator's order (:attr:`conditions`).
        negative_prompt : str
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
        init_image : InitImage, path, PIL.Image or (H, W, 3) uint8 array, optional
            Start from this image instead of pure noise (ControlNet img2img), e.g. a photo or a
            previous result to restyle with the scene's control images. Resized to the output
            size when it differs (with a :class:`~sq2img.errors.Sq2imgWarning`); recorded under
            ``init_image`` (file name and SHA-256, pixel hash, size).
        strength : float, optional
            With ``init_image``: how far it is noised before denoising, in (0, 1] (1 ignores its
            content); default :data:`~sq2img.generation.img2img.DEFAULT_STRENGTH`. Only
            ``int(steps * strength)`` denoising steps run. Recorded as ``options.strength``.

        Returns
        -------
        list of PIL.Image
            RGB images of ``width`` x ``height``; ``image.info`` holds their metadata, with one
            entry per unit in its ``controlnets`` list.
        """
        sampling, units = self.request(prompt, negative_prompt, units, **keywords)
        calls = self.image_calls(control_image, sampling, units, extra_metadata, inpaint, regions)
        return self.draw_calls(calls, progress)

    def request(
        self,
        prompt: str | SamplingOptions | None = None,
        negative_prompt: str = "",
        units: Sequence[ControlUnit] | None = None,
        **keywords: Any,
    ) -> tuple[SamplingOptions, tuple[ControlUnit, ...]]:
        """``(SamplingOptions, units)`` of :meth:`generate`'s arguments: given as values, or built from the
        prompt text and keywords (:class:`SamplingOptions` fields and ``controlnet_scale``,
        ``control_start``, ``control_end`` for every unit)."""
        if isinstance(prompt, SamplingOptions):
            if negative_prompt or keywords:
                given = "negative_prompt" if negative_prompt else sorted(keywords)[0]
                raise Sq2imgError(f"`{given}` goes into the SamplingOptions given as `prompt`, not beside it")
            sampling = prompt
        else:
            unknown = sorted(set(keywords) - set(SAMPLING_FIELDS) - set(UNIT_KEYWORDS))
            if unknown:
                raise TypeError(f"generate() got an unexpected keyword argument {unknown[0]!r}")
            fields = {key: value for key, value in keywords.items() if key in SAMPLING_FIELDS}
            sampling = SamplingOptions(prompt=prompt or "", negative_prompt=negative_prompt or "", **fields)
            if units is None:
                window = {key: value for key, value in keywords.items() if key in UNIT_KEYWORDS}
                units = units_for(self.conditions, **window)
            elif set(keywords) & set(UNIT_KEYWORDS):
                raise Sq2imgError("`controlnet_scale`, `control_start` and `control_end` go into `units`, not beside")
        units = tuple(units) if units is not None else units_for(self.conditions)
        if tuple(unit.condition for unit in units) != self.conditions:
            raise Sq2imgError(
                f"`units` are for {', '.join(unit.condition for unit in units) or 'no condition'}, not this"
                f" generator's conditions ({', '.join(self.conditions)}) in that order"
            )
        return sampling, units

    def image_calls(
        self,
        control_image: Any,
        sampling: SamplingOptions,
        units: Sequence[ControlUnit],
        extra_metadata: dict | None = None,
        inpaint: Any = None,
        regions: Any = None,
    ) -> list[ImageCall]:
        """The checked pipeline calls of :meth:`generate` (a request as values, :meth:`request`), one
        :class:`ImageCall` per image, for :meth:`draw_calls` to run (several requests' calls can run batched)."""
        controls = [
            as_control_image(image) for image in by_unit(control_image, self.conditions, "control_image", False)
        ]
        if len({control.size for control in controls}) > 1:
            sizes = ", ".join(
                f"{name} {c.size[0]}x{c.size[1]}" for name, c in zip(self.conditions, controls, strict=True)
            )
            raise Sq2imgError(f"control images differ in size ({sizes}); render them from one camera")
        if sampling.width is None:
            width, height = round_size(*controls[0].size)
            sampling = sampling.replace(width=width, height=height)
        width, height, num_images = sampling.width, sampling.height, sampling.num_images  # type: ignore[assignment]
        if inpaint is not None:
            inpaint.check(num_images)
        init = self._init_image(sampling.init_image, inpaint)
        if regions is not None:
            regions.check(width, height)
        prompt, negative_prompt = sampling.prompt, sampling.negative_prompt
        style = sampling.style
        if style is not None:
            style = style if isinstance(style, Style) else get_style(style)
            prompt, negative_prompt = style.apply(prompt, negative_prompt)
        options = sampling.to_record()
        unit_records = self.unit_records(controls, units)
        control = controls[0] if len(controls) == 1 else controls
        info, mask = self.info, None
        if inpaint is not None:
            info["pipeline"] = type(self.inpainting_pipeline).__name__
            mask = inpaint.mask(self.inpainting_pipeline.vae_scale_factor)
        start = None
        if init is not None:
            info["pipeline"] = type(self.img2img_pipeline).__name__
            start = (init.at_size(width, height), sampling.strength)
        embeddings, regional = self._prompts(prompt, negative_prompt, regions, sampling)
        info["scheduler"] = type(scheduler_for(sampling.sampler, self.scheduler_config)).__name__
        shared = {
            "version": __version__,
            "prompt": prompt,
            "negative_prompt": negative_prompt,
            "model": info,
            "controlnets": unit_records,
            **({"regions": regions.record()} if regions is not None else {}),
            **({"region_map_sha256": image_sha256(regions.image())} if regions is not None else {}),
            **({"init_image": init.record()} if init is not None else {}),
            **(extra_metadata or {}),
        }
        batchable = regions is None and inpaint is None and init is None and (self.family != "sdxl" or len(units) == 1)
        return [
            ImageCall(
                control=control,
                prompt=prompt,
                negative_prompt=negative_prompt,
                seed=sampling.seed + index,
                sampling=sampling,
                units=units,
                regional=regional,
                inpaint=inpaint and (inpaint.images[index], mask, float(inpaint.strength)),
                record=ImageRecord.of(
                    {**shared, "options": {**options, "seed": sampling.seed + index, "image_index": index}}
                ),
                label=f"image {index + 1}/{num_images}",
                batchable=batchable,
                embeddings=embeddings,
                start=start,
            )
            for index in range(num_images)
        ]

    def draw_calls(self, calls: Sequence[ImageCall], progress: Any = None, batch_size: int = 1) -> list[Any]:
        """Run :meth:`image_calls`' calls in order; their images, with metadata attached.

        Up to ``batch_size`` consecutive calls that differ only in prompts, seed and control images
        (no per-object prompts, no inpainting; for SDXL one ControlNet, as diffusers' SDXL pipeline
        takes a batch of one image per unit only) share one denoising loop, each image from its own
        seed's noise. A batched image is one-at-a-time's only up to rounding, not bit for bit: the
        batched UNet and ControlNets run other kernels (:meth:`_draw_batch`; docs/batch.md states
        the tested tolerance). It records ``batch`` (its loop's size and its place in it).
        ``progress`` as for :meth:`generate`.
        """
        total = sum(denoising_steps(call.sampling.steps, call.sampling.strength) for call in calls)
        bar = progress if progress is not None else _progress_bar(total, not self.progress)
        images = []
        try:
            for group in _batches(calls, batch_size):
                first = group[0]
                bar.set_postfix_str(f"{len(group)} images" if len(group) > 1 else first.label, refresh=False)
                arguments = [pipeline_arguments(c.embeddings, c.seed, c.sampling, c.units, bar) for c in group]
                drawing = self.inpainting_pipeline if first.inpaint else self.pipeline
                drawing = self.img2img_pipeline if first.start else drawing
                drawing.scheduler = scheduler_for(
                    first.sampling.sampler, self.scheduler_config
                )  # fresh: schedulers keep state
                if len(group) == 1:
                    with first.regional():
                        drawn = [self.draw(first.control, arguments[0], first.inpaint, first.start)]
                else:
                    drawn = self._draw_batch(group, arguments, bar)
                for index, (image, call) in enumerate(zip(drawn, group, strict=True)):
                    record = call.record
                    if len(group) > 1:
                        record = record.merged({"batch": {"images": len(group), "index": index}})
                    images.append(attach_metadata(image, record.to_json()))
                    if self.demo:
                        view = (record.to_json().get("camera") or {}).get("name")
                        which = f"the {view} image of seed {call.seed}" if view else f"the image of seed {call.seed}"
                        warnings.warn(f"{which}: {DEMO_WARNING}", DemoModelWarning, stacklevel=2)
        finally:
            if progress is None:
                bar.close()
        return images

    def _init_image(self, init_image, inpaint):
        """The call's :class:`InitImage` (None for text-to-image), refusing options that do not go with it."""
        if init_image is None:
            return None
        if inpaint is not None:
            raise Sq2imgError("`init_image` and `inpaint` do not combine: inpainting starts from the previous images")
        return InitImage.of(init_image, self.record_paths)

    def _draw_batch(self, group, arguments, bar):
        """One denoising loop for several compatible calls (seeds, prompts and control images as lists).

        Each prompt is encoded alone and (SD 1.x/2.x) each image decoded alone, as in its own call,
        so only the denoising loop runs batched. Its UNet and ControlNets still run matrix kernels
        chosen by the batch's shape, whose float sums differ in the last bits: on the CPUs measured
        an image moved by 1 level in 1-2 of 4096 pixels (some CPUs: none), SDXL's batched decode
        a few more.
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

    def _prompts(self, prompt, negative_prompt, regions, sampling):
        """The prompts' embeddings (encoded once per request) and a context for each pipeline call.

        Without ``regions`` the context does nothing; with them the embeddings are the global and
        regional prompts' concatenated, and the context installs masked cross-attention.
        """
        if regions is None:
            return prompt_embeddings(self.pipeline, self.family, [prompt], negative_prompt)[0], nullcontext
        embeddings, tokens = regional_embeddings(self.pipeline, self.family, prompt, negative_prompt, regions)
        scale = self.pipeline.vae_scale_factor
        latent = (sampling.height // scale, sampling.width // scale)
        segments = regions.query_segments(*latent, self.pipeline._execution_device)
        return embeddings, lambda: regional_attention(self.pipeline, segments, tokens)

    def draw(self, control: Any, arguments: dict[str, Any], inpaint: Any = None, start: Any = None) -> Any:
        """One pipeline call: text-to-image, with ``inpaint = (previous, mask, strength)`` the inpainting call,
        with ``start = (init image, strength)`` the img2img call.

        ``control`` is one image (one unit) or a list (several); ``arguments`` come from
        :func:`pipeline_arguments`. Inpainting at strength 1 draws the masked region from the seed's
        noise like a new image. Returns a PIL image.
        """
        if start is not None:
            image, strength = start
            return self.img2img_pipeline(image=image, control_image=control, strength=strength, **arguments).images[0]
        if inpaint is None:
            return self.pipeline(image=control, **arguments).images[0]
        previous, mask, strength = inpaint
        return self.inpainting_pipeline(
            image=previous, mask_image=mask, control_image=control, strength=strength, **arguments
        ).images[0]

    def generate_scene(
        self,
        scene: Scene,
        camera: Camera,
        prompt: str | None = None,
        negative_prompt: str | None = None,
        *,
        seed: int | None = None,
        renderer: Renderer | None = None,
        encoding: str = "disparity",
        scene_file: str | os.PathLike[str] | None = None,
        camera_name: str | None = None,
        **options: Any,
    ) -> list:
        """Render ``scene`` from ``camera`` into the units' control images, then :meth:`generate` from them.

        ``prompt``, ``negative_prompt`` and ``seed`` default to the scene's own (seed 0 when unset);
        the size defaults to the camera's rounded to a multiple of 8, and the conditions are
        rendered at that size (``encoding`` is the depth's). ``renderer`` (a
        :class:`sq2img.render.Renderer`) is created when not given. Returns the images, whose
        metadata also records the scene hash and the camera. Objects with a ``prompt`` get it inside
        their instance masks (:class:`~sq2img.generation.regional.RegionalPrompts`).
        """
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


# -- one pipeline per process --------------------------------------------------------------------
_SHARED: dict = {}


def _model_spec(model: Any, args: tuple, kwargs: dict) -> ModelSpec:
    """The :class:`ModelSpec` of :class:`Generator`'s and :func:`load_generator`'s arguments: a spec,
    or its fields (``model, controlnets, device, dtype, cpu_offload, offline`` in that order, then by name)."""
    if isinstance(model, ModelSpec):
        if args or kwargs:
            raise Sq2imgError("give a ModelSpec or its fields (model=, device=, ...), not both")
        return model
    return ModelSpec(model, *args, **kwargs)


def load_generator(model: ModelSpec | str | None = None, *args: Any, progress: bool = True, **kwargs: Any) -> Generator:
    """A :class:`Generator` shared within the process: the same :class:`ModelSpec` returns the same object.

    Takes a spec or its fields, as :class:`Generator` does. The CLI, ``reproduce`` and ``edit`` go
    through here, so a process loads the weights once. Only the latest generator is kept, so
    switching models frees the previous one. ``record_paths`` and ``progress`` are set on the shared
    generator without reloading it.
    """
    spec = _model_spec(model, args, kwargs)
    placement = resolve_placement(spec.device, spec.dtype, spec.cpu_offload)[:2]
    key = (
        fingerprints.model_record(models.base_model(spec.model)),
        tuple((condition, fingerprints.model_record(choice or "")) for condition, choice in spec.controlnets.items()),
        os.environ.get(models.CONTROLNET_ENV),
        *placement,
        spec.cpu_offload,
        hub.is_offline(spec.offline),
        tuple((fingerprints.model_record(lora.source), lora.weight) for lora in spec.loras),
        tuple(
            fingerprints.model_record(config) if config else None
            for config in (spec.model_config, spec.controlnet_config)
        ),
    )
    generator = _SHARED.get(key)
    if generator is None:
        _SHARED.clear()
        generator = Generator(spec, progress=progress)
        _SHARED[key] = generator
    generator.progress = progress
    generator.record_paths = spec.record_paths
    return generator


def clear_generators() -> None:
    """Forget the shared generator (frees its memory once no one else holds it)."""
    _SHARED.clear()
