"""The ``sq2img`` command: a thin shell over the library.

One module per command group (:mod:`.scenes`, :mod:`.generation`, :mod:`.edit`, :mod:`.batch`); each
subcommand has an ``add_<name>_parser`` function that declares its options and a ``_cmd_<name>``
function that calls the library. User errors (:class:`Sq2imgError`) become one line on stderr and
exit status 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import TYPE_CHECKING, NoReturn

from ..errors import Problems, Sq2imgError
from ..text import terminal_safe
from ..version import __version__
from .app import add_app_parser
from .batch import add_batch_parser
from .common import add_console_options, in_flags, library_noise
from .edit import add_edit_parser
from .generation import add_demo_model_parser, add_render_parser, add_reproduce_parser, add_styles_parser
from .scenes import (
    add_decompose_parser,
    add_depth_parser,
    add_export_parser,
    add_import_superdec_parser,
    add_info_parser,
    add_validate_parser,
)

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence
    from types import FrameType

_PARSERS = (
    add_info_parser,
    add_validate_parser,
    add_export_parser,
    add_import_superdec_parser,
    add_decompose_parser,
    add_depth_parser,
    add_render_parser,
    add_styles_parser,
    add_reproduce_parser,
    add_demo_model_parser,
    add_edit_parser,
    add_batch_parser,
    add_app_parser,
)


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors as one escaped, bounded line (exit 2), like every other user error."""

    def error(self, message: str) -> NoReturn:
        text = terminal_safe(message)
        text = text if len(text) <= 300 else text[:300] + "..."
        self.exit(2, f"{self.prog}: error: {text} (see {self.prog} --help)\n")


def _command_of(add: Callable[..., object]) -> str:
    """The subcommand an ``add_<name>_parser`` function declares (``import_superdec`` -> ``import-superdec``)."""
    return add.__name__.removeprefix("add_").removesuffix("_parser").replace("_", "-")


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser: every subcommand, or only the one ``argv`` runs.

    Declaring a subcommand's options imports what its defaults and choices come from (generation,
    conditions, the edit language), so a run builds only its own subcommand: ``sq2img info``
    starts without them. Without ``argv``, or when ``argv`` names no known subcommand (help,
    typos), every subcommand is declared.
    """
    parser = _Parser(prog="sq2img", description="Superquadric scenes to images.")
    parser.add_argument("--version", action="version", version=f"sq2img {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks for errors")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = next((a for a in argv or () if not a.startswith("-")), None)
    commands = {_command_of(add) for add in _PARSERS}
    for add in _PARSERS:
        if chosen not in commands or _command_of(add) == chosen:
            add(sub)
    add_console_options(parser, sub.choices.values())  # -q and --debug before or after the command
    return parser


def parse_arguments(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> argparse.Namespace:
    """``parser.parse_args(argv)``, with unknown options reported by the subcommand that got them.

    argparse leaves options no subcommand knows to the top-level parser, whose error names
    ``sq2img`` and its help; here they go to the subcommand's parser (``sq2img render: error:
    unrecognized arguments: --stpes (did you mean --steps?)``).
    """
    import difflib

    args, unknown = parser.parse_known_args(argv)
    if unknown:
        subcommands = next(action for action in parser._actions if isinstance(action, argparse._SubParsersAction))
        command = subcommands.choices[args.command]
        known = [option for option in command._option_string_actions if option.startswith("--")]
        guesses = [difflib.get_close_matches(word.partition("=")[0], known, n=1, cutoff=0.8) for word in unknown]
        hint = next((f" (did you mean {guess[0]}?)" for guess in guesses if guess), "")
        command.error(f"unrecognized arguments: {' '.join(unknown)}{hint}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (0 ok, 2 user error)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_arguments(build_parser(argv), argv)
    if not args.debug:
        return _run(args)
    previous = os.environ.get("SQ2IMG_DEBUG")
    os.environ["SQ2IMG_DEBUG"] = "1"  # libraries' own progress bars show (sq2img.generation.models.DEBUG_ENV)
    try:
        return _run(args)
    finally:
        if previous is None:
            os.environ.pop("SQ2IMG_DEBUG", None)
        else:
            os.environ["SQ2IMG_DEBUG"] = previous


def _run(args: argparse.Namespace) -> int:
    """Run the parsed command: user errors as one line (exit 2), the traceback with ``--debug``."""
    try:
        with library_noise(args.debug):
            return args.func(args)
    except Sq2imgError as exc:
        if args.debug:
            raise
        for line in exc.problems if isinstance(exc, Problems) else [str(exc)]:  # every problem, a line each
            print(f"sq2img: error: {terminal_safe(in_flags(line))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sq2img: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader (e.g. `| head`) stopped early: not an error; keep Python from complaining at exit
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115
        return 0


def _terminated(signum: int, frame: FrameType | None) -> NoReturn:
    # SIGTERM (kill, a timeout) unwinds like an error: temporary files are removed, the folder lock freed
    raise SystemExit(128 + signum)


def entry() -> NoReturn:
    """The ``sq2img`` console script and ``python -m sq2img``: :func:`main` with SIGTERM unwinding, then exit."""
    import signal

    signal.signal(signal.SIGTERM, _terminated)
    sys.exit(main())


if __name__ == "__main__":
    entry()
