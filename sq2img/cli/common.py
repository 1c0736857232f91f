"""What every subcommand shares: printing, view and backend options, warnings, flag names in errors."""

from __future__ import annotations

import contextlib
import sys
from typing import TYPE_CHECKING, Any

from ..contact import ContactOptions
from ..devices import THREADS_ENV, set_threads
from ..errors import DemoModelWarning, Sq2imgError, Sq2imgWarning
from ..text import terminal_safe

if TYPE_CHECKING:
    import argparse
    from collections.abc import Iterable, Iterator

    from ..camera import Camera
    from ..scene import Scene

# Library parameters and the flags that set them, so library errors name the flag the user typed.
FLAGS = {
    key: "--" + key.replace("_", "-")
    for key in ("steps", "guidance_scale", "controlnet_scale", "control_start", "control_end", "num_images", "seed")
}


def echo(*parts: object) -> None:
    print(*(terminal_safe(part) for part in parts), flush=True)


# -- console options shared by every command -----------------------------------------------------
GENERATION_THREADS = (
    "$SQ2IMG_THREADS, else torch's own: one per core; CPU pixels depend on it, and on a busy machine 1 is far faster"
)


def add_threads_option(
    p: argparse.ArgumentParser | argparse._ArgumentGroup,
    default: int | None = None,
    default_text: str = GENERATION_THREADS,
) -> None:
    """``--threads N``: torch CPU threads, the same option on every command that runs torch."""
    p.add_argument(
        "--threads", type=int, default=default, metavar="N", help=f"torch CPU threads (default: {default_text})"
    )


def apply_threads(args: argparse.Namespace) -> None:
    """Set torch's CPU threads from ``--threads``, else ``$SQ2IMG_THREADS``; neither: torch's own default.

    Generation keeps torch's default where nothing is asked, as pixels depend on the thread count:
    the same machine then draws (and reproduces) the same pixels whatever its load.
    """
    import os

    if args.threads is not None and args.threads < 1:
        raise Sq2imgError(f"--threads {args.threads}: must be at least 1: give a positive count")
    if args.threads is not None or os.environ.get(THREADS_ENV, "").strip():
        set_threads(args.threads)


def add_console_options(parser: argparse.ArgumentParser, subcommands: Iterable[argparse.ArgumentParser]) -> None:
    """``-q``/``--quiet`` and ``--debug`` on the top-level parser and after every subcommand.

    A subcommand's own ``-q`` keeps its help; its default is suppressed (as ``--debug``'s), so
    ``sq2img -q CMD`` and ``sq2img CMD -q`` both set ``args.quiet``.
    """
    import argparse

    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars (every command)")
    for command in subcommands:
        command.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
        quiet = command._option_string_actions.get("--quiet")
        if quiet is None:
            command.add_argument(
                "-q", "--quiet", action="store_true", default=argparse.SUPPRESS, help="no progress bars"
            )
        else:
            quiet.default = argparse.SUPPRESS


# -- depth ---------------------------------------------------------------------------------------
def add_camera_options(p: argparse.ArgumentParser, several: bool = True) -> None:
    """View selection shared by every rendering command (see :func:`sq2img.render.select_cameras`).

    ``several`` False (``edit``, one view per step) leaves out ``--all-cameras`` and ``--orbit``.
    """
    g = p.add_argument_group("views")
    g.add_argument("--camera", action="append", default=[], metavar="NAME", help="a scene camera (repeatable)")
    if several:
        g.add_argument("--all-cameras", action="store_true", help="every camera in the scene")
    g.add_argument("--view", choices=("auto",), help="add a generated 3/4 view framing the whole scene")
    if several:
        g.add_argument("--orbit", type=int, default=0, metavar="N", help="add N views around the scene")
        g.add_argument(
            "--orbit-from",
            choices=("auto", "inside", "outside"),
            default="auto",
            help="orbit views from inside the room (auto: when the scene has walls) or outside, around it",
        )
    g.add_argument("--size", metavar="WxH", help="image size for every view (default: the camera's, or 512x512)")


def add_gl_option(p: argparse.ArgumentParser) -> None:
    """``--gl``: the rendering backend (default ``$SQ2IMG_GL``, else auto)."""
    p.add_argument(
        "--gl",
        choices=("auto", "osmesa", "egl", "raycast"),
        default=None,
        help="auto (EGL on a GPU, else OSMesa), osmesa, egl or raycast (no OpenGL); default: $SQ2IMG_GL, else auto",
    )


def selected_cameras(args: argparse.Namespace, scene: Scene) -> list[tuple[str, Camera]]:
    """The ``(name, Camera)`` views chosen by the options of :func:`add_camera_options`."""
    from ..render import select_cameras

    return select_cameras(
        scene,
        args.camera,
        getattr(args, "all_cameras", False),  # absent where one view is rendered (edit)
        args.view,
        getattr(args, "orbit", 0),
        args.size,
        source=getattr(args, "scene", None),
        orbit_from=getattr(args, "orbit_from", "auto"),
    )


def add_depth_encoding_option(parser: argparse.ArgumentParser) -> None:
    """``--depth-encoding``, shared by every command that writes control images."""
    parser.add_argument(
        "--depth-encoding",
        choices=("disparity", "linear"),
        default="disparity",
        help="control image: disparity (inverse depth, as MiDaS-trained ControlNets expect; default) or linear",
    )


def add_physics_options(p: argparse.ArgumentParser) -> None:
    """``--strict-physics`` and the tolerances of the interpenetration and floating checks (:mod:`sq2img.contact`)."""
    g = p.add_argument_group("physics")
    g.add_argument(
        "--strict-physics",
        action="store_true",
        help="interpenetrating or floating objects are errors (exit 2, nothing written), not warnings",
    )
    g.add_argument(
        "--contact-tolerance",
        type=float,
        default=ContactOptions.contact_tolerance,
        metavar="M",
        help="objects may interpenetrate by up to M metres, e.g. legs in a rug (default %(default)s)",
    )
    g.add_argument(
        "--float-tolerance",
        type=float,
        default=ContactOptions.float_tolerance,
        metavar="M",
        help="objects may float up to M metres above what is below them (default %(default)s)",
    )


def contact_options(args: argparse.Namespace) -> ContactOptions:
    """The :class:`~sq2img.contact.ContactOptions` of the options of :func:`add_physics_options`."""
    tolerances = {"contact_tolerance": args.contact_tolerance, "float_tolerance": args.float_tolerance}
    return ContactOptions(**tolerances, strict=args.strict_physics)


class WarningLines:
    """Shows library warnings (:class:`Sq2imgWarning`) as one ``sq2img: warning:`` line each, once
    (:class:`DemoModelWarning`: every time, one per image)."""

    def __enter__(self) -> WarningLines:
        import warnings

        self._context = warnings.catch_warnings()
        self._context.__enter__()
        warnings.simplefilter("always", Sq2imgWarning)
        previous, shown = warnings.showwarning, set()

        def show(message, category, *rest, **kwargs):
            if not issubclass(category, Sq2imgWarning):
                previous(message, category, *rest, **kwargs)
            elif str(message) not in shown or issubclass(category, DemoModelWarning):  # e.g. the same unknown labels
                # in every view: said once; but every image of the demo model says that it is noise
                shown.add(str(message))
                from tqdm import tqdm

                # tqdm.write clears and redraws a progress bar
                tqdm.write(f"sq2img: warning: {terminal_safe(message)}", file=sys.stderr)

        warnings.showwarning = show
        return self

    def __exit__(self, *exc: Any) -> None:
        return self._context.__exit__(*exc)


# Libraries whose log lines and Python warnings are advice to their own developers (deprecations,
# "torchvision not installed", fp32 casting notes), not to someone running sq2img: shown with --debug only.
LIBRARIES = ("torch", "torchvision", "transformers", "diffusers", "huggingface_hub", "accelerate", "peft")


@contextlib.contextmanager
def library_noise(debug: bool = False) -> Iterator[None]:
    """Within the block, third-party libraries log errors only and their Python warnings are hidden.

    sq2img's own warnings (:class:`~sq2img.errors.Sq2imgWarning`) and every error still show;
    ``debug`` changes nothing. Libraries imported later read their level from the environment
    (``TRANSFORMERS_VERBOSITY``, ``DIFFUSERS_VERBOSITY``; a value the user set is kept).
    """
    import os
    import warnings

    if debug:
        yield
        return
    variables = {"TRANSFORMERS_VERBOSITY": "transformers", "DIFFUSERS_VERBOSITY": "diffusers"}
    saved_env = {name: os.environ.get(name) for name in variables}
    levels = {}
    for name, library in variables.items():
        os.environ.setdefault(name, "error")
        if f"{library}.utils.logging" in sys.modules:  # already configured: set it directly
            logging = sys.modules[f"{library}.utils.logging"]
            levels[logging] = logging.get_verbosity()
            logging.set_verbosity(logging.ERROR)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", module=rf"({'|'.join(LIBRARIES)})(\.|$)")
        try:
            yield
        finally:
            for name, value in saved_env.items():
                if value is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = value
            for logging, level in levels.items():
                logging.set_verbosity(level)


def _flag(parameter: str) -> str:
    """The CLI option for a library parameter named in an error (``controlnets['seg']`` -> ``--controlnet-seg``)."""
    import re

    unit = re.fullmatch(r"controlnets\['(\w+)'\]", parameter)
    if unit:
        return "--controlnet" if unit[1] == "depth" else f"--controlnet-{unit[1]}"
    special = {
        "controlnets": "--condition",
        "out_dir": "-o",
        "scene_file": "--scene",
        "size": "--size",
        "loras": "--lora",
    }
    special.update(sampler="--scheduler", out="-o", outdir="-o")
    return FLAGS.get(parameter) or special.get(parameter) or "--" + parameter.replace("_", "-")


def in_flags(message: str) -> str:
    """An error message with the library parameters it names in backticks shown as CLI options."""
    import re

    return re.sub(r"`([A-Za-z_][\w\[\]']*)`", lambda match: _flag(match[1]), message)
