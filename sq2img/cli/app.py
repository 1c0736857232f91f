"""The ``app`` command: a local web page to load, look at, edit and render scenes (:mod:`sq2img.app`)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..app import KEEP_HOURS
from ..errors import Sq2imgError
from ..limits import check_number
from ..scene import load_scene
from .common import add_gl_option, apply_threads, echo
from .generation import add_model_options

if TYPE_CHECKING:
    import argparse

INSTALL_HINT = "the app needs Gradio: pip install 'sq2img[app]' (in a checkout: pip install -e '.[app]')"


def add_app_parser(sub: Any) -> None:
    p = sub.add_parser("app", help="a local web app: load, look at, edit and render scenes in the browser")
    p.add_argument("scene", nargs="?", help="a .sq.json file to open; its folder's scenes are offered as examples")
    p.add_argument(
        "--scenes", metavar="DIR", help="folder of .sq.json scenes to offer (default: SCENE's folder, else examples/)"
    )
    p.add_argument("-o", "--out", default="out/app", help="the only folder the app writes (default: out/app)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, help="port (default: the first free one from 7860)")
    p.add_argument(
        "--keep-sessions",
        type=float,
        default=KEEP_HOURS,
        metavar="HOURS",
        help=f"remove page sessions' folders (edits, renders) unused this long (default {KEEP_HOURS:g} hours)",
    )
    add_gl_option(p)
    add_model_options(p)
    p.set_defaults(func=_cmd_app)


def _examples_folder() -> Path:
    """The repository's examples/ (a checkout), else the current folder."""
    bundled = Path(__file__).resolve().parents[2] / "examples"
    return bundled if bundled.is_dir() else Path.cwd()


def _cmd_app(args: argparse.Namespace) -> int:
    import importlib.util

    if importlib.util.find_spec("gradio") is None:
        raise Sq2imgError(INSTALL_HINT)
    apply_threads(args)
    if args.port is not None and not 1 <= args.port <= 65535:
        raise Sq2imgError(f"--port {args.port}: give a port from 1 to 65535")
    check_number(args.keep_sessions, "keep_hours", 0.01, 24 * 365, {"keep_hours": "--keep-sessions"})
    scene_name = None
    if args.scene:
        scene = Path(args.scene)
        if not scene.is_file() or not scene.name.endswith(".sq.json"):
            raise Sq2imgError(f"{args.scene}: no such .sq.json file")
        load_scene(scene)  # a broken scene fails here, with its line, not in the page
        scene_name = scene.name
    scenes = Path(args.scenes) if args.scenes else scene.parent if args.scene else _examples_folder()
    if not scenes.is_dir():
        raise Sq2imgError(f"--scenes {scenes}: no such folder")
    if args.scene and scene.resolve().parent != scenes.resolve():
        raise Sq2imgError(f"{args.scene}: the scene must be in the --scenes folder {scenes}")
    # the page's stack (render, generation, workflows) loads only for this command: `sq2img info` stays fast
    from ..app.ui import launch
    from ..app.workspace import Workspace
    from ..generation.options import ModelSpec
    from ..render.conditions import CONDITIONS

    controlnets = {name: getattr(args, f"controlnet_{name}") for name in CONDITIONS}
    models = ModelSpec(
        args.model,
        {k: v for k, v in controlnets.items() if v} or None,  # type: ignore[arg-type]  # None: depth, default ControlNet
        args.device,
        args.dtype,
        args.cpu_offload,
        args.offline,
    )
    workspace = Workspace(scenes, args.out, models, args.gl, args.keep_sessions)
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        echo(f"sq2img: warning: serving on {args.host}: anyone who can reach it can use the app")
    import faulthandler

    faulthandler.enable()  # a crash in a native library (GL, torch) says where, not only that the page stopped
    echo(f"sq2img app: scenes from {scenes}, writing {workspace.out}")
    workspace.warm_up()
    try:
        launch(workspace, scene_name, args.host, args.port, quiet=args.quiet)
    except OSError as exc:
        raise Sq2imgError(f"cannot serve on {args.host}:{args.port or 'a free port'}: {exc}") from None
    finally:
        workspace.close()
    return 0
