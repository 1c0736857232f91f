"""Scene commands: ``info``, ``validate``, ``export``, ``import-superdec``, ``decompose``, ``depth``."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any

from ..camera import auto_camera
from ..contact import check_physics
from ..errors import Sq2imgError
from ..io import check_not_an_input, output_folder
from ..scene import SceneFormatError, load_scene, save_scene
from ..text import terminal_safe
from .common import (
    WarningLines,
    add_camera_options,
    add_depth_encoding_option,
    add_gl_option,
    add_physics_options,
    add_threads_option,
    contact_options,
    echo,
    selected_cameras,
)

if TYPE_CHECKING:
    import argparse
    from collections.abc import Iterable

    from ..contact import ContactOptions
    from ..scene import Scene


# -- info ----------------------------------------------------------------------------------------
def add_info_parser(sub: Any) -> None:
    p = sub.add_parser("info", help="summarise a scene: objects, labels, primitives, bounds, cameras")
    p.add_argument("scene", help="a .sq.json file")
    p.set_defaults(func=_cmd_info)


def _format_vector(values: Iterable[float]) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in values) + ")"


def _cmd_info(args: argparse.Namespace) -> int:
    scene = load_scene(args.scene)
    primitive_count = sum(len(o.primitives) for o in scene.objects)
    counts = f"{len(scene.objects)} objects, {primitive_count} primitives"
    echo(f"{args.scene}: {counts}, units {scene.units}, up {scene.up}")
    if scene.objects:
        low, high = scene.bounds()
        echo(f"bounds: min {_format_vector(low)} max {_format_vector(high)} size {_format_vector(high - low)}")
    if scene.prompt:
        echo(f"prompt: {scene.prompt}")
    if scene.seed is not None:
        echo(f"seed: {scene.seed}")
    width = max([len(o.id) for o in scene.objects] + [2])
    for obj in scene.objects:
        echo(f"  {obj.id:<{width}}  {obj.label:<14} {len(obj.primitives):>3} primitives")
    for name, cam in scene.cameras.items():
        echo(
            f"camera {name}: at {_format_vector(cam.position)} looking at {_format_vector(cam.look_at)},"
            f" fov {cam.fov_deg:g} deg, {cam.width}x{cam.height}"
        )
    return 0


# -- validate ------------------------------------------------------------------------------------
def add_validate_parser(sub: Any) -> None:
    p = sub.add_parser("validate", help="check scene files; exit 0 when all are valid, 2 otherwise")
    p.add_argument("scenes", nargs="+", help=".sq.json files")
    p.add_argument(
        "--physical",
        action="store_true",
        help="also report objects that interpenetrate or float (warnings, unless --strict-physics)",
    )
    add_physics_options(p)
    p.set_defaults(func=_cmd_validate)


def _cmd_validate(args: argparse.Namespace) -> int:
    options = contact_options(args) if args.physical else None
    failed = 0
    for path in args.scenes:
        try:
            scene = load_scene(path)
        except SceneFormatError as exc:
            failed += 1
            for problem in exc.problems:
                print(terminal_safe(problem), file=sys.stderr)
        except Sq2imgError as exc:
            failed += 1
            print(terminal_safe(exc), file=sys.stderr)
        else:
            physics = _physics_lines(path, scene, options)
            # physics lines come only with options: not None there
            failed += bool(physics and options.strict)  # type: ignore[union-attr]
            if not (physics and options.strict):  # type: ignore[union-attr]
                warned = f"; {len(physics)} physics warnings" if physics else ""
                echo(f"{path}: ok ({len(scene.objects)} objects, {len(scene.cameras)} cameras{warned})")
    return 2 if failed else 0


def _physics_lines(path: str, scene: Scene, options: ContactOptions | None) -> list[str]:
    """Print the scene's interpenetrations and floating objects (``options`` None: none checked); return them."""
    if options is None:
        return []
    lines = check_physics(scene, options).lines()
    kind = "" if options.strict else "warning: "
    for line in lines:
        print(terminal_safe(f"{path}: {kind}{line}"), file=sys.stderr)
    return lines


# -- export --------------------------------------------------------------------------------------
def add_export_parser(sub: Any) -> None:
    p = sub.add_parser(
        "export", help="write the meshed scene as .glb/.gltf (+Y up, materials, cameras), .obj or .ply (scene frame)"
    )
    p.add_argument("scene", help="a .sq.json file")
    p.add_argument("output", help="output mesh file; format from the suffix")
    p.add_argument("--resolution", type=int, default=32, help="vertices around each primitive (default 32)")
    p.set_defaults(func=_cmd_export)


def _cmd_export(args: argparse.Namespace) -> int:
    from ..interop import export_scene

    path = export_scene(load_scene(args.scene), args.output, resolution=args.resolution)
    echo(f"wrote {path}")
    return 0


# -- import-superdec -----------------------------------------------------------------------------
def add_import_superdec_parser(sub: Any) -> None:
    p = sub.add_parser("import-superdec", help="convert an official SuperDec .npz output to a scene")
    p.add_argument("npz", help="SuperDec output (.npz)")
    p.add_argument("-o", "--out", required=True, help="output .sq.json")
    p.add_argument("--up", choices=("y", "z"), default="y", help="up axis of the data (SuperDec: y, the default)")
    p.add_argument("--min-size", type=float, default=1e-3, help="drop primitives whose largest semi-axis is smaller")
    p.set_defaults(func=_cmd_import_superdec)


def _cmd_import_superdec(args: argparse.Namespace) -> int:
    from ..interop import import_superdec

    check_not_an_input(args.out, {"input": args.npz})
    scene, report = import_superdec(args.npz, up=args.up, min_size=args.min_size)
    if scene.objects:
        scene = scene.replace(cameras={"auto": auto_camera(scene.bounds(), scene.up)})
    save_scene(scene, args.out)
    echo(f"{args.npz}: {len(scene.objects)} objects; {report.summary()}")
    echo(f"wrote {args.out}")
    return 0


# -- decompose -----------------------------------------------------------------------------------
def add_decompose_parser(sub: Any) -> None:
    # Options are declared here, not in sq2img.decompose, so that building the parser never imports torch.
    p = sub.add_parser("decompose", help="fit superquadrics to a point cloud, mesh or scene (SuperDec)")
    p.add_argument("input", help="point cloud (.ply .xyz .npy .npz), mesh (.obj .stl .off .ply) or scene (.glb .gltf)")
    p.add_argument("-o", "--out", required=True, help="output scene (.sq.json)")
    p.add_argument("--labels", help="per-point instance ids: .npy, .txt or a .ply with a 'label' vertex property")
    p.add_argument(
        "--label-names", help='instance id -> name: JSON {"0": "sofa"} or text lines \'0 sofa\' (ids become names)'
    )
    p.add_argument("--segment", action="store_true", help="split an unlabelled scene (RANSAC planes, then DBSCAN)")
    p.add_argument("--no-shell", action="store_true", help="with --segment: drop the floor, ceiling and wall boxes")
    p.add_argument("--no-refine", action="store_true", help="network only, skip the Levenberg-Marquardt refinement")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto", help="torch device (default auto)")
    p.add_argument("--max-primitives", type=int, default=None, help="at most this many primitives per object")
    p.add_argument(
        "--network-views",
        type=int,
        choices=(1, 6, 24),
        default=None,
        help="orientations the network sees each object in, the best kept (default 6: each axis up)",
    )
    p.add_argument("--as-object", action="store_true", help="treat a multi-node mesh file as a single object")
    p.add_argument(
        "--settle", action="store_true", help="drop floating objects onto what is below them (e.g. feet above a floor)"
    )
    p.add_argument(
        "--up",
        choices=("z", "y"),
        default="z",
        help="up axis of the input and the scene (default z; glTF is turned from +Y)",
    )
    p.add_argument("--weights", default=None, help="network weights (.safetensors); default: the shipped ones")
    add_threads_option(p, default_text="$SQ2IMG_THREADS, else the CPUs the current load leaves free")
    p.set_defaults(func=_cmd_decompose)


def _cmd_decompose(args: argparse.Namespace) -> int:
    from ..decompose.command import run

    return run(args, echo)


def add_depth_parser(sub: Any) -> None:
    p = sub.add_parser("depth", help="render depth maps, ControlNet images, instance masks and previews")
    p.add_argument("scene", help="a .sq.json file")
    p.add_argument("-o", "--out", default="out", help="output folder (default: out)")
    add_camera_options(p)
    add_gl_option(p)
    add_depth_encoding_option(p)
    p.add_argument(
        "--conditions",
        default="depth,normal,seg",
        metavar="LIST",
        help="condition images to write, comma-separated: depth (as _control.png), normal, seg (+ legend .json),"
        " edges (default: depth,normal,seg)",
    )
    p.add_argument("--seg-map", metavar="FILE", help="JSON table of labels -> ADE20K classes over the built-in one")
    p.add_argument("--resolution", type=int, default=32, help="mesh vertices around each primitive (default 32)")
    p.set_defaults(func=_cmd_depth)


def _condition_names(text: str) -> list[str]:
    """``"depth,seg"`` -> ``["depth", "seg"]``, each checked (with a suggestion) before anything renders."""
    from ..render.conditions import get_condition

    names = [name.strip() for name in text.split(",") if name.strip()]
    if not names:
        raise Sq2imgError("--conditions needs at least one condition, e.g. depth,normal,seg")
    return [get_condition(name).name for name in names]


def _cmd_depth(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..render import Renderer, view_stems, write_outputs
    from ..render.segmentation import resolve_seg_map

    conditions = _condition_names(args.conditions)
    seg_map = resolve_seg_map(args.seg_map) if "seg" in conditions or args.seg_map else None
    scene = load_scene(args.scene)
    views = selected_cameras(args, scene)
    stems = view_stems(args.scene, [name for name, _ in views])
    with output_folder(args.out), Renderer(args.gl, resolution=args.resolution) as renderer, WarningLines():
        for name, camera in tqdm(views, desc="rendering", unit="view", disable=len(views) < 2 or args.quiet):
            result = renderer.render(scene, camera)
            stem = stems[name]
            paths = write_outputs(result, args.out, stem, args.depth_encoding, conditions, seg_map)
            parts = ",".join(path.name[len(stem) + 1 :] for path in paths.values())
            echo(f"{name} ({camera.width}x{camera.height}, {renderer.backend}): wrote {args.out}/{stem}_{{{parts}}}")
    return 0
