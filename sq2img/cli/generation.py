"""Image generation commands: ``render``, ``styles``, ``reproduce``, and the options ``edit`` shares."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..devices import DEVICES, DTYPES, resolve_placement
from ..errors import Sq2imgError, gather, raise_problems
from ..io import atomic_write_bytes, output_folder
from ..limits import check_seed, denoising_steps, random_seed
from ..sampler_names import SAMPLERS
from ..scene import load_scene
from ..styles import get_style, load_styles, prompts_folder
from ..text import terminal_safe
from .common import (
    FLAGS,
    WarningLines,
    add_camera_options,
    add_depth_encoding_option,
    add_gl_option,
    add_threads_option,
    apply_threads,
    echo,
    selected_cameras,
)

if TYPE_CHECKING:
    import argparse
    from collections.abc import Sequence
    from pathlib import Path

    from ..camera import Camera
    from ..generation.generator import Generator
    from ..generation.options import ControlUnit, ModelSpec, SamplingOptions
    from ..scene import Scene
    from ..views import CarrySource


def add_model_options(p: argparse.ArgumentParser, recorded: bool = False) -> None:
    """``--model``, ``--controlnet[-NAME]``, ``--lora``, ``--model-config``, ``--controlnet-config``, ``--device``,
    ``--dtype``, ``--cpu-offload``, ``--offline``, ``--threads``, ``--quiet``.

    With ``recorded``, the defaults are None: "as recorded in the image" (for ``reproduce``).
    """
    from ..generation import CONTROLNET_ENV, DEFAULT_CONTROLNETS, DEFAULT_MODEL, MODEL_ENV
    from ..render.conditions import CONDITIONS

    model = "as recorded" if recorded else f"${MODEL_ENV}, else {DEFAULT_MODEL}"
    g = p.add_argument_group("model")
    g.add_argument(
        "--model",
        metavar="ID|DIR|FILE",
        help=f"base model: hub id, diffusers folder or single-file .safetensors checkpoint (default: {model})",
    )
    for name in CONDITIONS:
        default = DEFAULT_CONTROLNETS["sd"].get(name, "none")
        if name == "depth":
            default = f"${CONTROLNET_ENV}, else {default} (SDXL: a depth SDXL one)"
        flags = ("--controlnet", "--controlnet-depth") if name == "depth" else (f"--controlnet-{name}",)
        g.add_argument(
            *flags,
            dest=f"controlnet_{name}",
            metavar="ID|DIR|FILE",
            help=f"{name} ControlNet (default: {'as recorded' if recorded else default})",
        )
    g.add_argument(
        "--lora",
        action="append",
        metavar="PATH|ID[:WEIGHT]",
        help="a LoRA on the base model, .safetensors file, folder or hub id (owner/repo[/FILE]), weight default 1;"
        " repeatable" + (" (default: as recorded; any --lora replaces them all)" if recorded else ""),
    )
    g.add_argument(
        "--model-config",
        metavar="ID|DIR",
        help="for a single-file --model: a diffusers folder or hub id with its configs"
        f" (default: {'as recorded' if recorded else 'inferred from the file, e.g. the SD 1.5 or SDXL base repo'})",
    )
    g.add_argument(
        "--controlnet-config",
        metavar="ID|DIR",
        help="for single-file ControlNets: a diffusers ControlNet folder or hub id with their config"
        f" (default: {'as recorded' if recorded else 'inferred from the file'})",
    )
    g.add_argument(
        "--device", choices=DEVICES, default=None if recorded else "auto", help="default: auto (cuda, mps, cpu)"
    )
    g.add_argument(
        "--dtype",
        choices=DTYPES,
        default=None if recorded else "auto",
        help="default: auto (fp16 on GPU, fp32 on CPU); fp16 loads a model's fp16 weight files where it has them",
    )
    g.add_argument(
        "--cpu-offload", action="store_true", help="keep models on the CPU, each moved to the GPU while it runs"
    )
    g.add_argument("--offline", action="store_true", default=None, help="never download (as HF_HUB_OFFLINE=1)")
    add_threads_option(g)
    g.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="no progress bars: only the lines saying what was written (third-party warnings: --debug only)",
    )
    g.add_argument(
        "--record-paths",
        action="store_true",
        help="record absolute paths of the scene file and model folders in image metadata"
        " (default: names and SHA-256 only, so shared images reveal no local paths)",
    )


def add_condition_option(p: argparse.ArgumentParser) -> None:
    """``--condition NAME[=ID][:SCALE]``, repeatable: the ControlNet units of ``render`` and ``edit``."""
    from ..render.conditions import CONDITIONS

    p.add_argument(
        "--condition",
        action="append",
        metavar="NAME[=ID][:SCALE]",
        help=f"a ControlNet unit: condition ({', '.join(CONDITIONS)}), optionally its ControlNet and scale"
        " (default scale: --controlnet-scale); repeat for several, e.g. --condition depth --condition seg:0.6"
        " (default: depth)",
    )
    if "--seg-map" not in p._option_string_actions:
        p.add_argument("--seg-map", metavar="FILE", help="JSON table of labels -> ADE20K classes for the seg condition")


def _parse_condition(text: str) -> tuple[str, str | None, float | None]:
    """``(name, controlnet or None, scale or None)`` of a ``--condition``: ``seg``, ``seg:0.6``, ``seg=ID:0.6``."""
    from ..render.conditions import get_condition

    spec, scale = text, None
    head, colon, tail = text.rpartition(":")
    if colon:
        try:
            spec, scale = head, float(tail)
        except ValueError:
            pass  # part of a folder name, not a scale
    name, equals, controlnet = spec.partition("=")
    try:
        get_condition(name)
    except Sq2imgError as exc:
        raise Sq2imgError(f"--condition {text}: {exc}") from None
    if equals and not controlnet:
        raise Sq2imgError(f"--condition {text}: no ControlNet after '='; use NAME=ID[:SCALE]")
    if scale is not None and not scale >= 0:
        raise Sq2imgError(f"--condition {text}: the scale must be >= 0, got {tail}")
    return name, controlnet or None, scale


def control_units(args: argparse.Namespace) -> tuple[dict[str, str | None], dict[str, float]]:
    """``(controlnets, scales)`` of ``--condition`` and ``--controlnet-NAME``: dicts by condition, in unit order."""
    controlnets, scales = {}, {}
    for text in args.condition or ["depth"]:
        name, controlnet, scale = _parse_condition(text)
        if name in controlnets:
            raise Sq2imgError(f"--condition {text}: {name} is given twice; give each condition once")
        flag = getattr(args, f"controlnet_{name}", None)
        if controlnet and flag and controlnet != flag:
            option = "--controlnet" if name == "depth" else f"--controlnet-{name}"
            raise Sq2imgError(f"--condition {text} and {option} {flag} name two ControlNets for {name}; give one")
        controlnets[name] = controlnet or flag
        scales[name] = args.controlnet_scale if scale is None else scale
    return controlnets, scales


def add_generation_options(p: argparse.ArgumentParser) -> None:
    """Prompt, sampling and model options shared by ``render`` and ``edit`` (camera options are separate)."""
    from ..generation.options import ControlUnit, SamplingOptions

    g = p.add_argument_group("generation")
    g.add_argument("--prompt", help="what to draw (default: the scene's prompt)")
    g.add_argument("--negative-prompt", help="what to avoid (default: the scene's)")
    g.add_argument("--style", metavar="NAME", help="a prompt preset from prompts/ (`sq2img styles` lists them)")
    g.add_argument(
        "--seed",
        type=int,
        help="seed of the first image; image i uses seed+i; -1: a random one, printed and recorded"
        " (default: the scene's, else random)",
    )
    g.add_argument(
        "--scheduler",
        "--sampler",
        dest="sampler",
        metavar="NAME",
        help=f"sampler by its A1111 name, quoted or with _ for spaces: {', '.join(SAMPLERS)} (default: unipc)",
    )
    g.add_argument("--steps", type=int, default=SamplingOptions.steps, help="denoising steps (default %(default)s)")
    g.add_argument(
        "--guidance-scale", type=float, default=SamplingOptions.guidance_scale, help="CFG scale (default %(default)s)"
    )
    g.add_argument(
        "--controlnet-scale",
        type=float,
        default=ControlUnit.scale,
        help="ControlNet strength (default %(default)s)",
    )
    g.add_argument(
        "--control-start",
        type=float,
        default=ControlUnit.start,
        help="fraction of the steps before the ControlNet acts (default %(default)s)",
    )
    g.add_argument(
        "--control-end",
        type=float,
        default=ControlUnit.end,
        help="fraction of the steps after which it stops (default %(default)s)",
    )
    g.add_argument(
        "--num-images", type=int, default=SamplingOptions.num_images, help="images per camera (default %(default)s)"
    )
    _add_overwrite_option(g)
    if "--size" not in p._option_string_actions:  # normally it comes with add_camera_options
        g.add_argument("--size", metavar="WxH", help="image size, multiples of 8 (default: the camera's, rounded to 8)")
    add_model_options(p)


def add_init_image_options(p: argparse.ArgumentParser) -> None:
    """``--init-image`` and ``--strength``: ControlNet img2img from a given image."""
    from ..generation import DEFAULT_STRENGTH

    g = p.add_argument_group("image to image")
    g.add_argument(
        "--init-image",
        metavar="IMG",
        help="start from this image (a photo, a previous result) instead of noise and redraw it under the"
        " scene's control images (ControlNet img2img); resized to the output size when it differs",
    )
    g.add_argument(
        "--strength",
        type=float,
        metavar="S",
        help=f"with --init-image: how far it is noised before denoising, above 0 to 1 (1 keeps nothing of it;"
        f" default {DEFAULT_STRENGTH}, A1111's denoising strength)",
    )


def check_init_image(args: argparse.Namespace) -> None:
    """Refuse ``--strength`` without ``--init-image``, and an init image that cannot be read."""
    from ..generation.img2img import InitImage

    if args.init_image is None:
        if args.strength is not None:
            raise Sq2imgError("--strength needs --init-image (the image to start from)")
        return
    InitImage.from_file(args.init_image)  # readable, or one line saying why not


def _add_overwrite_option(group: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    group.add_argument(
        "--overwrite",
        action="store_true",
        help="replace images an earlier run wrote into the output folder (default: refuse, naming them)",
    )


# -- flags -> option values: the one place the CLI maps its flags to the library's fields -----------
def model_spec(args: argparse.Namespace, controlnets: dict) -> ModelSpec:
    """The :class:`~sq2img.generation.options.ModelSpec` of the model flags, for the units' ``controlnets``."""
    from ..generation.options import ModelSpec

    return ModelSpec(
        args.model,
        controlnets,
        args.device,
        args.dtype,
        args.cpu_offload,
        args.offline,
        loras=lora_values(args),
        model_config=args.model_config,
        controlnet_config=args.controlnet_config,
        record_paths=args.record_paths,
    )


def lora_values(args: argparse.Namespace) -> tuple:
    """The :class:`~sq2img.generation.lora.Lora` s of ``--lora``, their errors naming the flag."""
    from ..generation.lora import as_loras

    names = {f"loras[{index}].weight": f"the weight of --lora {text}" for index, text in enumerate(args.lora or [])}
    return as_loras(args.lora, names)


def unit_values(args: argparse.Namespace, controlnets: dict, scales: dict) -> tuple[ControlUnit, ...]:
    """The :class:`~sq2img.generation.options.ControlUnit` s of ``--condition``, ``--controlnet-scale`` and
    the window flags (:func:`control_units`), their errors naming those flags."""
    from ..generation.options import ControlUnit, parameter_names

    with parameter_names(unit_flags(args)):
        return tuple(
            ControlUnit(name, None, scales[name], args.control_start, args.control_end) for name in controlnets
        )


def sampling_values(
    args: argparse.Namespace,
    prompt: str = "",
    seed: int | None = None,
    scene_seed: int | None = None,
    styled: bool = True,
) -> SamplingOptions:
    """The :class:`~sq2img.generation.options.SamplingOptions` of the generation flags, their errors naming
    those flags. The seed is ``seed`` when given, else :func:`chosen_seed` of ``--seed`` and ``scene_seed``;
    ``styled`` False leaves ``--style`` out (``edit``: each step has its own)."""
    from ..generation.options import SamplingOptions, parameter_names

    check_init_image(args)
    with parameter_names({**FLAGS, "strength": "--strength"}):
        sampling = SamplingOptions(
            prompt=prompt,
            negative_prompt=args.negative_prompt or "",
            style=get_style(args.style) if styled and args.style else None,
            steps=args.steps,
            guidance_scale=args.guidance_scale,
            sampler=args.sampler,
            num_images=args.num_images,
            init_image=args.init_image,
            strength=args.strength,
        )
        return sampling.replace(
            seed=seed if seed is not None else chosen_seed(args.seed, scene_seed, sampling.num_images)
        )


def generation_values(
    args: argparse.Namespace, scene: Scene
) -> tuple[ModelSpec, tuple[ControlUnit, ...], SamplingOptions]:
    """``(ModelSpec, units, SamplingOptions)`` of ``render``'s flags; the scene gives the default prompt,
    negative prompt and seed."""
    controlnets, scales = control_units(args)
    prompt = args.prompt if args.prompt is not None else scene.prompt
    if not prompt:
        raise Sq2imgError(f'no prompt: pass --prompt "..." or set "prompt" in {getattr(args, "scene", "the scene")}')
    units = unit_values(args, controlnets, scales)
    sampling = sampling_values(args, prompt, scene_seed=scene.seed)
    if args.negative_prompt is None:
        sampling = sampling.replace(negative_prompt=scene.negative_prompt or "")
    return model_spec(args, controlnets), units, sampling


def generator_from_args(args: argparse.Namespace, controlnets: dict) -> Generator:
    """The process-wide :class:`sq2img.generation.Generator` for the model options in ``args``."""
    from ..generation import load_generator

    return load_generator(model_spec(args, controlnets), progress=not args.quiet)


def check_models(args: argparse.Namespace, controlnets: dict) -> None:
    """Refuse, before anything is written and with every problem at once (exit 2): a device, dtype or
    offload this machine lacks, a base model or ControlNet that cannot be had (a missing local path,
    a hub id neither cached nor reachable) or does not fit, and LoRAs that cannot be had (a hub LoRA
    is fetched now, before the pipeline loads).

    Reads configs only (and LoRA files), no model weights.
    """
    from ..generation.lora import lora_file
    from ..generation.models import base_model, check_model_choices

    problems: list[str] = []
    spec = gather(problems, model_spec, args, controlnets)
    if spec is not None:
        gather(problems, resolve_placement, spec.device, spec.dtype, spec.cpu_offload)
        for lora in spec.loras:
            gather(problems, lora_file, lora, spec.offline)
        configs = (spec.model_config, spec.controlnet_config)
        gather(problems, check_model_choices, base_model(spec.model), controlnets, spec.offline, *configs)
    raise_problems(problems)


def unit_flags(args: argparse.Namespace) -> dict[str, str]:
    """:data:`FLAGS` with each unit's scale: ``--condition seg:SCALE`` where given so, else ``--controlnet-scale``."""
    flags = {
        f"controlnet_scale[{name!r}]": "--controlnet-scale" if scale is None else f"--condition {name}:SCALE"
        for name, _, scale in map(_parse_condition, args.condition or ["depth"])
    }
    return {**FLAGS, **flags}


def chosen_seed(seed: int | None, scene_seed: int | None, count: int = 1) -> int:
    """The first image's seed: ``--seed``, else the scene's; -1 or neither is a random one (A1111), printed.

    Checked so that the ``count`` images' seeds ``seed .. seed + count - 1`` are all valid.
    """
    seed = seed if seed is not None else scene_seed
    if seed is None or seed == -1:
        seed = random_seed(count)
        echo(f"seed {seed} (random; --seed {seed} draws these images again)")
    return check_seed(seed, count, names=FLAGS)


def _generation_cameras(args: argparse.Namespace, scene: Scene) -> list[tuple[str, Camera]]:
    """The selected views at generation size: ``--size`` (multiples of 8), else each camera's rounded to 8."""
    from ..generation import check_size, round_size

    cameras = selected_cameras(args, scene)
    if args.size:
        for _, camera in cameras[:1]:
            check_size(camera.width, camera.height)
        return cameras
    return [(name, camera.with_size(*round_size(camera.width, camera.height))) for name, camera in cameras]


def add_render_parser(sub: Any) -> None:
    p = sub.add_parser("render", help="render control images for the scene's cameras, then generate images")
    p.add_argument("scene", help="a .sq.json file")
    p.add_argument("-o", "--out", default="out", help="output folder (default: out)")
    add_camera_options(p)
    add_gl_option(p)
    add_depth_encoding_option(p)
    add_condition_option(p)
    add_generation_options(p)
    add_init_image_options(p)
    g = p.add_argument_group("views that agree")
    g.add_argument(
        "--carry",
        action="store_true",
        help="each view keeps what earlier views' images show of its surfaces (nearest camera first) and"
        " generates only the pixels seen for the first time",
    )
    g.add_argument(
        "--carry-from",
        action="append",
        metavar="IMAGE",
        help="carry this image, drawn earlier (by another run, of this scene or an earlier version of it, with"
        " the same prompt and style), into every view: its render files beside it, else rendered again from its"
        " scene; it is copied beside the images, which record it as their source; repeatable",
    )
    g.add_argument(
        "--carry-strength",
        type=float,
        default=None,
        metavar="S",
        help="with --carry or --carry-from, 0 to 1: 0 pastes the carried pixels exactly (default); more re-noises"
        " them that much",
    )
    p.set_defaults(func=_cmd_render)


def _cmd_render(args: argparse.Namespace) -> int:
    from ..render import view_stems

    apply_threads(args)
    scene = load_scene(args.scene)
    problems: list[str] = []  # every problem of the options and models, one run, before anything is written
    chosen = gather(problems, control_units, args)
    values = gather(problems, generation_values, args, scene) if chosen else None
    given = []
    if values:
        models, units, sampling = values
        args.carry_strength = gather(problems, _carry_strength, args, sampling.steps, sampling.init_image)
        if args.carry_from:
            given = gather(problems, _carried_images, args, sampling) or []
    if chosen:
        gather(problems, check_models, args, chosen[0])
    # None only with problems, which raise_problems raises
    cameras: list[tuple[str, Camera]] = gather(problems, _generation_cameras, args, scene)  # type: ignore[assignment]
    raise_problems(problems)
    stems = view_stems(args.scene, [name for name, _ in cameras])
    with output_folder(args.out):
        _render_and_generate(args, models, units, sampling, cameras, stems, given)
    return 0


def _carry_strength(args: argparse.Namespace, steps: int, init_image: Any) -> float | None:
    """``--carry-strength`` checked against ``--carry``, ``--carry-from`` and ``--init-image`` (None without them)."""
    carrying = args.carry or args.carry_from
    if args.carry_strength is not None and not carrying:
        raise Sq2imgError("--carry-strength is the strength of --carry or --carry-from; add one or drop it")
    if not carrying:
        return args.carry_strength
    from ..edit.carry import check_strength

    if init_image is not None:
        flag = "--carry" if args.carry else "--carry-from"
        raise Sq2imgError(f"{flag} and --init-image do not combine: carried views inpaint over earlier views")
    return check_strength(args.carry_strength or 0.0, steps, "--carry-strength")


def _carried_images(args: argparse.Namespace, sampling: SamplingOptions) -> list[tuple[CarrySource, Path]]:
    """The ``--carry-from`` images as carry sources (checked: nothing is written before), and where they go."""
    from pathlib import Path

    from ..views import image_carry_sources

    sources = image_carry_sources(args.carry_from, args.scene, sampling, "--carry-from")
    names = [Path(path).name for path in args.carry_from]
    if len(set(names)) < len(names):
        raise Sq2imgError("--carry-from: two images of one file name; the images record their sources by name")
    for path in map(Path, args.carry_from):
        target = Path(args.out) / path.name
        if target.exists() and not target.samefile(path) and target.read_bytes() != path.read_bytes():
            raise Sq2imgError(
                f"--carry-from {path}: {target} is another file of that name, and the source must lie beside the"
                " images it carries into; rename one of them or use another -o"
            )
    return [(source, Path(path)) for source, path in zip(sources, args.carry_from, strict=True)]


def _render_and_generate(
    args: argparse.Namespace,
    models: ModelSpec,
    units: tuple[ControlUnit, ...],
    sampling: SamplingOptions,
    cameras: list[tuple[str, Camera]],
    stems: dict[str, str],
    given: Sequence[tuple[CarrySource, Path]] = (),
) -> None:
    """The views as :class:`sq2img.views.Job` s: control images of every view first, then the images.

    ``given``: ``(CarrySource, path)`` of the ``--carry-from`` images, copied beside the images."""
    from pathlib import Path

    from tqdm.auto import tqdm

    from ..generation import load_generator
    from ..render import Renderer
    from ..render.outputs import control_file_name
    from ..render.segmentation import resolve_seg_map
    from ..views import check_new_images, draw_views, job_fields, prepare, view_jobs

    conditions = models.conditions
    seg_map = resolve_seg_map(args.seg_map) if "seg" in conditions or args.seg_map else None
    seg_map_name = Path(args.seg_map).name if args.seg_map else None
    fields = job_fields(models.replace(loras=()), units, sampling)
    fields["loras"] = list(args.lora or [])  # as typed: the jobs' hashes name them so
    jobs = view_jobs(args.scene, cameras, stem=stems.get, encoding=args.depth_encoding, **fields)
    if not args.overwrite:
        check_new_images(jobs, args.out)
    written_names = {name for job in jobs for name in job.image_names()}
    for _, path in given:
        if path.name in written_names:
            raise Sq2imgError(
                f"--carry-from {path}: this render writes an image of that name, and the source must lie beside"
                " its images; use another -o (or another --seed or camera)"
            )
    views = []
    # control images first: they are useful even without weights
    with Renderer(args.gl) as renderer, WarningLines():
        for job in jobs:
            views.append(prepare(job, renderer, args.out, seg_map, seg_map_name, args.record_paths))
            written = ", ".join(str(Path(args.out) / control_file_name(job.name, name)) for name in conditions)
            size = f"{job.camera_record['width']}x{job.camera_record['height']}"
            echo(f"{job.camera} ({size}, {renderer.backend}): wrote {written} and depth")
    for _, path in given:  # beside the images that record it as their source, for reproduce
        if not (Path(args.out) / path.name).exists():
            atomic_write_bytes(Path(args.out) / path.name, path.read_bytes())
    generator = load_generator(models, progress=not args.quiet)
    total = len(views) * sampling.num_images * denoising_steps(sampling.steps, sampling.strength)
    with tqdm(total=total, desc="generating", unit="step", disable=args.quiet) as bar, WarningLines():
        carry = {"carry": args.carry, "carry_strength": args.carry_strength or 0.0, "given": [s for s, _ in given]}
        for paths in draw_views(views, generator, args.out, progress=bar, **carry):
            for path in paths:
                (echo if args.quiet else tqdm.write)(terminal_safe(f"wrote {path}"))


def add_demo_model_parser(sub: Any) -> None:
    p = sub.add_parser(
        "demo-model",
        help="write a tiny random SD + ControlNet pipeline that runs every generation command offline (draws noise)",
    )
    p.add_argument("folder", help="a new folder: gets model/, controlnet/, controlnet_seg/ and a README")
    p.set_defaults(func=_cmd_demo_model)


def _cmd_demo_model(args: argparse.Namespace) -> int:
    from ..generation.demo_model import write_demo_model

    folder, written = write_demo_model(args.folder)
    state = "wrote" if written else "already there:"
    echo(f"{state} {folder} (model/, controlnet/, controlnet_seg/: random weights, this model draws noise)")
    flags = f"--model {folder / 'model'} --controlnet {folder / 'controlnet'}"
    echo(f"try: sq2img render examples/living_room.sq.json {flags} --size 64x64 --steps 2 -o out/demo-offline")
    echo(f"(or set SQ2IMG_MODEL={folder / 'model'} SQ2IMG_CONTROLNET={folder / 'controlnet'} for every command)")
    return 0


def add_styles_parser(sub: Any) -> None:
    p = sub.add_parser("styles", help="list the prompt style presets (prompts/, or $SQ2IMG_PROMPTS)")
    p.add_argument("name", nargs="?", help="show this preset in full")
    p.set_defaults(func=_cmd_styles)


def _cmd_styles(args: argparse.Namespace) -> int:
    if args.name:
        style = get_style(args.name)
        echo(f"{style.name}: {style.description}\n  prompt:   {style.template}\n  negative: {style.negative_prompt}")
        echo(f"  file:     {style.source}")
        return 0
    styles = load_styles()
    width = max([len(name) for name in styles] + [4])
    for name, style in styles.items():
        echo(f"{name:<{width}}  {style.description}")
    echo(f"({len(styles)} presets in {prompts_folder()}; use one with --style NAME)")
    return 0


def add_reproduce_parser(sub: Any) -> None:
    p = sub.add_parser("reproduce", help="regenerate an image from the metadata in its PNG")
    p.add_argument("image", help="a PNG written by sq2img render, with its control image beside it")
    p.add_argument("-o", "--out", required=True, help="output folder (not the image's own)")
    p.add_argument(
        "--scene",
        metavar="FILE",
        help="the unchanged scene file, to re-render a missing control image (default: the recorded name beside"
        " the image)",
    )
    p.add_argument(
        "--init-image",
        metavar="IMG",
        help="the init image of an img2img image (default: the recorded name beside the image)",
    )
    _add_overwrite_option(p)
    add_model_options(p, recorded=True)
    p.set_defaults(func=_cmd_reproduce)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from ..render.conditions import CONDITIONS
    from ..reproduce import reproduce

    apply_threads(args)
    overrides = {name: getattr(args, f"controlnet_{name}") for name in CONDITIONS}
    with WarningLines():
        path, identical = reproduce(
            args.image,
            args.out,
            args.model,
            {name: choice for name, choice in overrides.items() if choice},
            args.device,
            args.dtype,
            args.cpu_offload,
            args.offline,
            not args.quiet,
            scene_file=args.scene,
            record_paths=args.record_paths,
            loras=lora_values(args) if args.lora else None,
            model_config=args.model_config,
            controlnet_config=args.controlnet_config,
            overwrite=args.overwrite,
            init_image=args.init_image,
        )
    from ..edit.carry import carry_note
    from ..edit.lock import lock_note
    from ..metadata import read_metadata

    batch = read_metadata(args.image).get("batch")
    other = "another model, device, dtype, torch thread count or kind of machine (other kernels round differently)"
    why = f"it was drawn in a batch of {batch['images']}, which runs other kernels" if batch else other
    state = "identical pixels" if identical else f"pixels differ: {why}"
    record = read_metadata(path)
    echo(f"wrote {path} ({state}{lock_note(record)}{carry_note(record)})")
    return 0
