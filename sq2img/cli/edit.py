"""The ``edit`` command: an edit script applied to a scene, one rendered (and generated) view per step."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..errors import Sq2imgError
from ..limits import MAX_TILE_WIDTH, MIN_TILE_WIDTH, check_integer, check_seed
from ..scene import load_scene
from ..text import terminal_safe
from .common import (
    FLAGS,
    WarningLines,
    add_camera_options,
    add_depth_encoding_option,
    add_gl_option,
    add_physics_options,
    apply_threads,
    contact_options,
    echo,
    selected_cameras,
)
from .generation import (
    add_condition_option,
    add_generation_options,
    add_init_image_options,
    check_models,
    chosen_seed,
    control_units,
    generator_from_args,
    sampling_values,
    unit_values,
)

if TYPE_CHECKING:
    import argparse

    from ..camera import Camera
    from ..scene import Scene


def add_edit_parser(sub: Any) -> None:
    p = sub.add_parser("edit", help="apply an edit script (.sqe) to a scene; render and generate each 'render' step")
    p.add_argument("scene", help="a .sq.json file (never modified)")
    p.add_argument("script", help="edit script (.sqe); see docs/edit-language.md")
    p.add_argument("-o", "--out", required=True, help="output folder")
    add_camera_options(p, several=False)
    add_gl_option(p)
    add_depth_encoding_option(p)
    add_condition_option(p)
    p.add_argument("--depth-only", action="store_true", help="write control images and scenes only; no model needed")
    p.add_argument(
        "--tile-width", type=int, default=256, help="contact sheet column width in pixels, 16 to 2048 (default 256)"
    )
    _add_lock_options(p)
    add_physics_options(p)
    add_generation_options(p)
    add_init_image_options(p)
    p.set_defaults(func=_cmd_edit)


def _add_lock_options(p: argparse.ArgumentParser) -> None:
    from ..edit.lock import DEFAULT_MARGIN

    g = p.add_argument_group("region lock")
    g.add_argument(
        "--lock",
        action="store_true",
        help="regenerate only the pixels a geometric edit changed; the rest stay the previous image's"
        " (as 'lock on' at the top of the script)",
    )
    g.add_argument(
        "--lock-margin",
        type=float,
        default=DEFAULT_MARGIN,
        metavar="F",
        help="margin added around the changed region and feathered, as a fraction of the image's shorter side,"
        " 0 to 0.5 (default %(default)s: 15 px at 512x512, 4 px at 128x128)",
    )
    g.add_argument(
        "--carry",
        action="store_true",
        help="region-lock, and keep the pixels of moved objects (and of all they still show) from the previous"
        " image; regenerate only what has no source there (as 'carry on' at the top of the script)",
    )
    g.add_argument(
        "--carry-strength",
        type=float,
        default=0.0,
        metavar="S",
        help="0 to 1: 0 pastes the carried pixels exactly (default); more re-noises them that much in a second"
        " inpainting pass so light and shadow can adjust",
    )


def _checked_plan(
    args: argparse.Namespace, scene: Scene, cameras: dict[str, Camera], settings: dict[str, Any]
) -> list[Any]:
    """The script's plan; with several problems, one line each on stderr (as a compiler), then the count."""
    import sys
    from pathlib import Path

    from ..edit import EditErrors, check_script

    try:
        with WarningLines():  # what an edit made interpenetrate or float: one line each
            return check_script(scene, Path(args.script), cameras=cameras, physics=contact_options(args), **settings)
    except EditErrors as exc:
        if args.debug:
            raise
        for error in exc.errors:
            print(f"sq2img: error: {terminal_safe(error)}", file=sys.stderr)
        raise Sq2imgError(exc.summary) from None


def _cmd_edit(args: argparse.Namespace) -> int:
    from ..edit.lock import check_margin
    from ..edit.session import (
        CONTACT_SHEET,
        check_new_images,
        check_outputs,
        check_prompts,
        check_seeds,
        resolve_cameras,
        write_edit_sequence,
    )
    from ..generation import check_size
    from ..render import Renderer, parse_size
    from ..render.segmentation import resolve_seg_map

    apply_threads(args)
    scene = load_scene(args.scene)
    views = selected_cameras(args, scene)
    if len(views) != 1:
        raise Sq2imgError(
            f"edit renders one view per step but {len(views)} were chosen; pass one --camera (or --view auto)"
            " and switch views with 'camera NAME' lines in the script"
        )
    generating = not args.depth_only
    if args.depth_only and (args.init_image or args.strength is not None):
        raise Sq2imgError("--init-image and --strength are for generated images; drop them or --depth-only")
    if generating and args.size:
        check_size(*parse_size(args.size))
    cameras, default = resolve_cameras(scene, views[0], args.size, multiple=8 if generating else 1)
    seed: int | None
    if generating:
        seed = chosen_seed(args.seed, scene.seed, args.num_images)
    else:  # the step scenes record it; no images depend on it
        seed = None if args.seed in (None, -1) else check_seed(args.seed, names=FLAGS)
    settings = {"prompt": args.prompt, "negative": args.negative_prompt, "seed": seed, "style": args.style}
    settings["lock"], settings["carry"] = args.lock, args.carry
    check_margin(args.lock_margin, "--lock-margin")
    if generating:
        from ..edit.carry import check_strength

        check_strength(args.carry_strength, args.steps, "--carry-strength")
    check_integer(args.tile_width, "--tile-width", MIN_TILE_WIDTH, MAX_TILE_WIDTH)
    controlnets, scales = control_units(args)
    seg_map = resolve_seg_map(args.seg_map) if "seg" in controlnets or args.seg_map else None
    plan = _checked_plan(args, scene, cameras, settings)
    protected = [args.scene, args.script]
    count = args.num_images if generating else 1
    check_outputs(plan, args.out, protected, count, tuple(controlnets))
    if generating and not args.overwrite:
        check_new_images(plan, args.out, count)
    sampling = units = None
    if generating:  # everything the script needs is checked before the (slow) model load
        units = unit_values(args, controlnets, scales)
        # steps, guidance, sampler, images, init image (every fully generated step starts from it; locked
        # steps inpaint as before); each step has its own prompt, style and seed
        sampling = sampling_values(args, seed=seed, styled=False).replace(negative_prompt="")
        check_prompts(plan, args.script)
        check_seeds(plan, args.script, sampling.num_images)
        check_models(args, controlnets)
    generator = generator_from_args(args, controlnets) if generating else None
    with Renderer(args.gl) as renderer, WarningLines():
        written = write_edit_sequence(
            plan,
            args.out,
            renderer=renderer,
            cameras=cameras,
            default_camera=default,
            encoding=args.depth_encoding,
            conditions=tuple(controlnets),
            seg_map=seg_map,
            generator=generator,
            sampling=sampling,
            units=units,
            tile_width=args.tile_width,
            protected=[args.scene, args.script],
            progress=not args.quiet,
            lock_margin=args.lock_margin,
            overwrite=args.overwrite,
            carry_strength=args.carry_strength,
        )
    from ..edit.lock import describe

    locking = any(files.step.lock or files.step.carry for files in written)
    for files in written:
        images = "".join(f", {path}" for path in [*files.images, *([files.mask] if files.mask else []), *files.layers])
        echo(f"{files.step.stem} ({files.camera}): {files.control}{images}, {files.scene}")
        if locking and files.lock is not None:
            echo(describe(files.step, files.lock))
    if written:
        echo(f"wrote {len(written)} steps and {args.out}/{CONTACT_SHEET}")
    else:
        echo(f"{args.script}: no 'render' lines, so nothing was rendered")
    return 0
