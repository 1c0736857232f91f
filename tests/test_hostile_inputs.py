"""Hostile and careless inputs (issue 11): each is one line on stderr, exit 2, inputs untouched, and no
partial output under a final name. Everything goes through the real CLI (and the tiny offline pipeline
where an image is needed); the cases are numbered as in the issue."""

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from PIL.PngImagePlugin import PngInfo

from sq2img.cli import main
from sq2img.errors import Sq2imgError
from sq2img.metadata import METADATA_KEY, read_metadata

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "examples" / "living_room.sq.json"
TINY = ["--gl", "raycast", "--size", "64x64", "--steps", "2", "--quiet"]
pytestmark = pytest.mark.usefixtures("single_torch_thread")


# -- helpers -------------------------------------------------------------------------------------
def files_under(folder):
    """``{relative path: bytes}`` of every file under ``folder``."""
    folder = Path(folder)
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def one_line_error(argv, capsys):
    """Run the CLI; assert exit 2 and exactly one ``sq2img: error:`` line on stderr; return that line."""
    status = main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 2, err
    assert len(lines) == 1 and lines[0].startswith("sq2img: error: "), err
    assert "Traceback" not in err
    return lines[0]


def cloud(count=600, seed=0):
    from sq2img.decompose.network import data

    rng = np.random.default_rng(seed)
    return data.sample_object(data.random_parts(rng, "table"), count, rng)[0]


def write_scene(path, change=None, text=None):
    document = json.loads(SCENE.read_text())
    if change is not None:
        change(document)
    Path(path).write_text(text if text is not None else json.dumps(document))
    return Path(path)


def craft(png, target, change):
    """Copy ``png`` to ``target`` with its sq2img record replaced by ``change(record)`` (same pixels)."""
    with Image.open(png) as image:
        record = json.loads(image.info[METADATA_KEY])
        info = PngInfo()
        record = change(record)
        info.add_itxt(METADATA_KEY, record if isinstance(record, str) else json.dumps(record))
        image.save(target, pnginfo=info)
    return Path(target)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory, tiny_pipeline_args):
    """A folder with one generated image (``living_room_front_seed1234.png``) and its control image."""
    out = tmp_path_factory.mktemp("rendered")
    assert main(["render", str(SCENE), "--camera", "front", "-o", str(out), *TINY, *tiny_pipeline_args]) == 0
    return out / "living_room_front_seed1234.png"


@pytest.fixture
def gallery(rendered, tmp_path):
    """A copy of the rendered image and its control image in ``tmp_path / "gallery"``."""
    folder = tmp_path / "gallery"
    folder.mkdir()
    for path in rendered.parent.iterdir():
        if path.suffix == ".png":
            shutil.copy(path, folder)
    return folder / rendered.name


# -- 1. names from metadata stay inside their folders --------------------------------------------
@pytest.mark.parametrize("name", ["../victim.py", "/ABSOLUTE/victim.py", "sub/../../victim.py", "..", "a\0b"])
def test_1_control_image_name_cannot_escape_the_output_folder(gallery, tmp_path, capsys, tiny_pipeline_args, name):
    victim = tmp_path / "victim.py"
    victim.write_text("print('keep me')\n")
    name = name.replace("/ABSOLUTE", str(tmp_path))
    (gallery.parent / "living_room_front_control.png").unlink()  # else the name would be read first
    crafted = craft(gallery, gallery.parent / "crafted.png", lambda r: {**r, "control_images": {"depth": name}})
    before = files_under(tmp_path)
    line = one_line_error(["reproduce", crafted, "-o", tmp_path / "again", *tiny_pipeline_args], capsys)
    assert "not a plain file name" in line
    assert files_under(tmp_path) == before  # nothing written anywhere, the victim untouched


def test_1_control_image_is_never_read_from_outside_the_images_folder(gallery, tmp_path, capsys, tiny_pipeline_args):
    secret = tmp_path / "secret.png"
    shutil.copy(gallery.parent / "living_room_front_control.png", secret)
    outside = {"depth": "../secret.png"}
    crafted = craft(gallery, gallery.parent / "crafted.png", lambda r: {**r, "control_images": outside})
    (gallery.parent / "link.png").symlink_to(secret)
    linked = craft(gallery, gallery.parent / "linked.png", lambda r: {**r, "control_images": {"depth": "link.png"}})
    for image in (crafted, linked):
        line = one_line_error(["reproduce", image, "-o", tmp_path / "again", *tiny_pipeline_args], capsys)
        assert "refusing to use it" in line
    assert not (tmp_path / "again").exists()


def test_1_scene_name_from_metadata_is_joined_to_the_images_folder_only(gallery, tmp_path, capsys, tiny_pipeline_args):
    (gallery.parent / "living_room_front_control.png").unlink()
    shutil.copy(SCENE, tmp_path / "living_room.sq.json")  # right hash, but outside the image's folder
    crafted = craft(gallery, gallery.parent / "c.png", lambda r: {**r, "scene": {**r["scene"], "file": "../x"}})
    assert "not a plain file name" in one_line_error(
        ["reproduce", crafted, "-o", tmp_path / "o", *tiny_pipeline_args], capsys
    )
    line = one_line_error(["reproduce", gallery, "-o", tmp_path / "o", *tiny_pipeline_args], capsys)
    assert "pass the unchanged scene with --scene" in line
    argv = ["reproduce", gallery, "-o", tmp_path / "o", "--scene", SCENE, "--quiet", *tiny_pipeline_args]
    assert main([str(a) for a in argv]) == 0


def _json_values():
    from hypothesis import strategies as st

    scalars = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=30)
    return st.recursive(
        scalars,
        lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3),
        max_leaves=6,
    )


def test_1_reproduce_on_fuzzed_metadata_only_raises_the_projects_error(gallery, tmp_path, tiny_pipeline_dir):
    """Any record (a field replaced by any JSON value, or any JSON at all): Sq2imgError or success, never
    another exception, and nothing written outside the output folder."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    from sq2img.reproduce import reproduce

    base = read_metadata(gallery)
    paths = [(key,) for key in base] + [("options", k) for k in base["options"]] + [("model", k) for k in base["model"]]
    paths += [("camera", k) for k in base["camera"]] + [("scene", k) for k in base["scene"]]
    models = (tiny_pipeline_dir / "model", tiny_pipeline_dir / "controlnet")
    before = files_under(tmp_path)
    shown = {p.name for p in gallery.parent.iterdir()} | {"fuzz.png"}

    @settings(max_examples=120, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.sampled_from(paths), _json_values(), st.booleans(), _json_values())
    def check(path, value, whole, document):
        def change(record):
            if whole:
                return document
            record = json.loads(json.dumps(record))
            target = record
            for key in path[:-1]:
                target = target[key]
            target[path[-1]] = value
            return json.dumps(record, allow_nan=True)

        crafted = craft(gallery, gallery.parent / "fuzz.png", change)
        out = tmp_path / "fuzz_out"
        try:
            reproduce(crafted, out, *models, device="cpu", progress=False)
        except Sq2imgError:
            pass
        written = {k for k in files_under(tmp_path) if not k.startswith(("fuzz_out/", "gallery/"))}
        assert written == set(before) - {k for k in before if k.startswith("gallery/")}
        assert {p.name for p in gallery.parent.iterdir()} == shown

    check()


# -- 2. an output that is one of the inputs ------------------------------------------------------
def test_2_decompose_refuses_to_overwrite_its_inputs(tmp_path, capsys):
    points = tmp_path / "cloud.xyz"
    np.savetxt(points, cloud())
    labels = tmp_path / "l.npy"
    np.save(labels, np.zeros(600, dtype=int))
    before = files_under(tmp_path)
    assert "is the input file" in one_line_error(["decompose", points, "-o", points], capsys)
    line = one_line_error(["decompose", points, "--labels", labels, "-o", labels], capsys)
    assert "is the --labels file" in line
    np.savez(tmp_path / "superdec.npz", scale=np.ones((1, 1, 3)))
    before = files_under(tmp_path)
    line = one_line_error(["import-superdec", tmp_path / "superdec.npz", "-o", tmp_path / "superdec.npz"], capsys)
    assert "is the input file" in line
    assert files_under(tmp_path) == before


# -- 3. upper bounds everywhere, checked before any work -------------------------------------------
@pytest.mark.parametrize(
    "field, value, message",
    [
        ("steps", 1e9, "options.steps must be a whole number from 1 to 1000"),
        ("steps", "abc", "options.steps must be a whole number"),
        ("width", 65536, "options.width must be a whole number from 1 to 8192"),
        ("seed", 2**70, "options.seed must be a whole number from 0 to 4294967295"),
        ("guidance_scale", float("nan"), "options.guidance_scale must be a finite number"),
    ],
)
def test_3_metadata_options_are_bounded(gallery, tmp_path, capsys, tiny_pipeline_args, field, value, message):
    def change(record):
        record["options"][field] = value
        return json.dumps(record, allow_nan=True)

    crafted = craft(gallery, gallery.parent / "crafted.png", change)
    line = one_line_error(["reproduce", crafted, "-o", tmp_path / "again", *tiny_pipeline_args], capsys)
    assert message in line and not (tmp_path / "again").exists()


LOCKED = {
    "mode": "locked",
    "feather_px": 16,
    "margin_px": 16,
    "regenerated_fraction": 0.1,
    "previous_images": ["a.png"],
    "previous_sha256": ["0"],
    "mask": "m.png",
    "mask_sha256": "0",
}


@pytest.mark.parametrize(
    "change, message",
    [
        ({"init_image": "photo.png", "options": {"strength": 0.5}}, "field 'init_image' must be a dict"),
        ({"init_image": {"file": "p.png", "image_sha256": "0"}, "options": {"strength": "x"}}, "options.strength"),
        ({"init_image": {"file": "../p.png", "image_sha256": "0"}, "options": {"strength": 0.5}}, "not a plain file"),
        ({"edit": {"region_lock": {**LOCKED, "feather_px": "wide"}}}, "edit.region_lock.feather_px must be"),
        ({"edit": {"region_lock": {**LOCKED, "previous_images": [3]}}}, "region_lock.previous_images must list"),
        ({"edit": {"region_lock": {**LOCKED, "previous_images": ["../victim.png"]}}}, "not a plain file name"),
        ({"edit": {"region_lock": LOCKED}, "options": {"image_index": 10**9}}, "options.image_index must be"),
    ],
)
def test_3_img2img_and_lock_fields_are_checked(gallery, tmp_path, capsys, tiny_pipeline_args, change, message):
    def crafted_record(record):
        record["options"].update(change.get("options", {}))
        record.update({key: value for key, value in change.items() if key != "options"})
        return json.dumps(record)

    crafted = craft(gallery, gallery.parent / "crafted.png", crafted_record)
    line = one_line_error(["reproduce", crafted, "-o", tmp_path / "again", *tiny_pipeline_args], capsys)
    assert message in line and not (tmp_path / "again").exists()


@pytest.mark.parametrize("width", ["30000", "0", "-5"])
def test_3_tile_width_is_checked_before_any_step_is_written(tmp_path, capsys, width):
    script = tmp_path / "a.sqe"
    script.write_text("render a\nrender b\n")
    argv = ["edit", SCENE, script, "-o", tmp_path / "out", "--depth-only", "--gl", "raycast", "--tile-width", width]
    assert "--tile-width must be a whole number from 16 to 2048" in one_line_error(argv, capsys)
    assert not (tmp_path / "out").exists()


def test_3_cli_and_python_api_share_the_limits(tmp_path, capsys, tiny_pipeline_args):
    from sq2img.generation import load_generator

    argv = ["render", SCENE, "-o", tmp_path / "o", *TINY, *tiny_pipeline_args]
    assert "--steps must be a whole number from 1 to 1000" in one_line_error([*argv, "--steps", "100000"], capsys)
    assert "--num-images must be a whole number from 1 to 64" in one_line_error([*argv, "--num-images", "1000"], capsys)
    assert "--guidance-scale must be a finite number" in one_line_error([*argv, "--guidance-scale", "nan"], capsys)
    assert not (tmp_path / "o").exists()
    generator = load_generator(*tiny_pipeline_args[1::2], device="cpu", progress=False)
    control = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(Sq2imgError, match="^steps must be a whole number from 1 to 1000"):
        generator.generate(control, "a room", steps=10**9)
    with pytest.raises(Sq2imgError, match="is more than|pixels"):
        generator.generate(control, "a room", width=8192, height=8192, steps=1)


# -- 4. metadata names files, it does not reveal where they are ------------------------------------
def test_4_metadata_records_names_and_hashes_unless_asked_for_paths(rendered, tmp_path, tiny_pipeline_args):
    with Image.open(rendered) as image:
        text = image.info[METADATA_KEY] + image.info["parameters"]
    assert str(ROOT) not in text and str(rendered.parent) not in text and "/tmp" not in text
    record = read_metadata(rendered)
    assert record["scene"]["file"] == "living_room.sq.json" and len(record["scene"]["sha256"]) == 64
    assert record["model"]["model"] == "model" and len(record["model"]["model_config_sha256"]) == 64
    argv = ["render", SCENE, "--camera", "front", "-o", tmp_path, *TINY, *tiny_pipeline_args, "--record-paths"]
    assert main([str(a) for a in argv]) == 0
    record = read_metadata(tmp_path / rendered.name)
    assert record["scene"]["path"] == str(SCENE) and record["model"]["model"] == tiny_pipeline_args[1]
    again = tmp_path / "again"  # paths recorded: reproduce finds the model folders itself (their configs match)
    assert main(["reproduce", str(tmp_path / rendered.name), "-o", str(again), "--quiet"]) == 0
    assert os.path.isfile(again / rendered.name)


# -- 5-14: every case through the real CLI ---------------------------------------------------------
def _png_header_only(path, width, height):
    """A PNG whose header claims ``width`` x ``height`` (no pixel data: opening it reads only the header)."""
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    Path(path).write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b""))
    return path


def _primitive(document, **values):
    document["objects"][0]["primitives"][0].update(values)


def _camera(document, **values):
    document["cameras"]["front"].update(values)


def _up_along_view(document):
    camera = document["cameras"]["front"]
    camera["up"] = [b - a for a, b in zip(camera["position"], camera["look_at"], strict=True)]


def _scene_case(change=None, text=None):
    def build(tmp, ctx):
        scene = write_scene(tmp / "s.sq.json", change, text)
        return ["depth", scene, "--all-cameras", "--gl", "raycast", "-o", tmp / "out"]

    return build


def _edit_case(script):
    def build(tmp, ctx):
        (tmp / "e.sqe").write_text(script)
        return ["edit", SCENE, tmp / "e.sqe", "-o", tmp / "out", "--depth-only", "--gl", "raycast"]

    return build


def _reproduce_case(change):
    def build(tmp, ctx):
        gallery = tmp / "gallery"
        gallery.mkdir()
        shutil.copy(ctx["image"].parent / "living_room_front_control.png", gallery)
        crafted = craft(ctx["image"], gallery / ctx["image"].name, change)
        return ["reproduce", crafted, "-o", tmp / "out", *ctx["tiny"]]

    return build


def _decompose_case(write, *extra):
    def build(tmp, ctx):
        return ["decompose", write(tmp), "-o", tmp / "out" / "o.sq.json", "--device", "cpu", *extra]

    return build


def _save(name, array, how=np.save):
    def write(tmp):
        if how is np.savez:
            np.savez(tmp / name, **array)
        else:
            how(tmp / name, array)
        return tmp / name

    return write


def _foreign_library_model(tmp, ctx):
    model = Path(shutil.copytree(ctx["tiny_dir"] / "model", tmp / "model"))
    index = json.loads((model / "model_index.json").read_text())
    index["unet"] = ["no_such_library_xyz", "UNet2DConditionModel"]
    (model / "model_index.json").write_text(json.dumps(index))
    image = _reproduce_case(lambda r: r)(tmp, ctx)[1]
    return ["reproduce", image, "-o", tmp / "out", "--model", model, "--controlnet", ctx["tiny_dir"] / "controlnet"]


def _bomb(tmp, ctx):
    return ["reproduce", _png_header_only(tmp / "bomb.png", 20000, 20000), "-o", tmp / "out"]


def _existing_file_as_out(tmp, ctx):
    (tmp / "out").write_text("not a folder")
    return ["depth", SCENE, "--gl", "raycast", "-o", tmp / "out"]


def _colliding_cameras(document):
    document["cameras"] = {"x y": document["cameras"]["front"], "x_y": document["cameras"]["corner"]}


def _many_primitives(document):
    primitive = document["objects"][0]["primitives"][0]
    document["objects"][0]["primitives"] = [primitive] * 8193


def _labels_case(tmp):
    points = np.concatenate([cloud(600, seed) for seed in range(2)])
    np.save(tmp / "p.npy", points)
    np.save(tmp / "l.npy", np.arange(len(points)))  # 1200 one-point objects
    return tmp / "p.npy"


def _unknown_ansi_camera(tmp, ctx):
    return ["depth", SCENE, "--camera", "\x1b[2J\x1b[31mfront", "--gl", "raycast", "-o", tmp / "out"]


CASES = {
    "5 scale 1e308": (_scene_case(lambda d: _primitive(d, scale=[1e308, 1, 1])), "scale[0]: must be <= 1e+06"),
    "5 quaternion 1e200": (_scene_case(lambda d: _primitive(d, rotation=[1e200, 1e200, 0, 0])), "rotation[0]"),
    "5 camera at 1e308": (_scene_case(lambda d: _camera(d, position=[1e308, 0, 0])), "position[0]: must be <="),
    "5 camera at -1e308": (_scene_case(lambda d: _camera(d, position=[0, -1e308, 0])), "position[1]: must be >="),
    "5 up along the view": (_scene_case(_up_along_view), "parallel to the view direction"),
    "5 400-digit scale": (
        _scene_case(lambda d: _primitive(d, scale=[10**400, 1, 1])),
        "scale[0]: must be a number of at most 1e+300, got a 401-digit number",
    ),
    "5 5000-digit seed": (
        _scene_case(text=SCENE.read_text().replace('"seed": 1234', '"seed": ' + "9" * 5000)),
        "a 5000-digit integer",
    ),
    "5 100k-deep nesting": (_scene_case(text="[" * 100000 + "]" * 100000), "nested too deeply"),
    "6 5000-digit seed": (_edit_case("seed " + "9" * 5000 + "\nrender a\n"), "a 5000-character number"),
    "6 300-character render name": (_edit_case("render " + "n" * 300 + "\n"), "longer than 100 characters"),
    "6 save x.json": (_edit_case('save "x.json"\nrender a\n'), "must end in .sq.json"),
    "7 record is a list": (_reproduce_case(lambda r: [1, 2]), "must be a JSON object"),
    "7 no model": (_reproduce_case(lambda r: {k: v for k, v in r.items() if k != "model"}), "'model' must be"),
    "7 no options": (_reproduce_case(lambda r: {k: v for k, v in r.items() if k != "options"}), "'options' must be"),
    "7 steps abc": (_reproduce_case(lambda r: {**r, "options": {**r["options"], "steps": "abc"}}), "options.steps"),
    "7 seed 2**70": (_reproduce_case(lambda r: {**r, "options": {**r["options"], "seed": 2**70}}), "options.seed"),
    "7 20000x20000 PNG": (_bomb, "too large"),
    "7 model_index.json of an unknown library": (_foreign_library_model, "cannot load model"),
    "8 labels of the wrong length": (
        _decompose_case(_save("c.npz", {"points": cloud(), "labels": np.arange(5)}, np.savez)),
        "5 labels for 600 points",
    ),
    "8 npy of strings": (_decompose_case(_save("s.npy", np.array([["a", "b", "c"]] * 40))), "are not numbers"),
    "8 coordinates near 1e300": (
        _decompose_case(_save("h.xyz", cloud().astype(np.float64) * 1e300, np.savetxt)),
        "rescale the points",
    ),
    "8 import-superdec npy of strings": (
        lambda tmp, ctx: ["import-superdec", _save("s.npy", np.array(["a"]))(tmp), "-o", tmp / "out" / "x.sq.json"],
        "not a .npz archive",
    ),
    "9 -o is a file": (_existing_file_as_out, "exists and is not a folder"),
    "11 camera names with one stem": (_scene_case(_colliding_cameras), "cameras 'x y' and 'x_y'"),
    "12 one point": (_decompose_case(_save("one.xyz", np.zeros((1, 3)), np.savetxt)), "has only 1 point "),
    "12 identical points": (_decompose_case(_save("same.xyz", np.ones((100, 3)), np.savetxt)), "identical points"),
    "12 collinear points": (
        _decompose_case(_save("line.xyz", np.outer(np.linspace(0, 1, 100), [1, 2, 3]), np.savetxt)),
        "collinear points",
    ),
    "12 3000 tiny objects": (
        lambda tmp, ctx: _decompose_case(_labels_case, "--labels", tmp / "l.npy")(tmp, ctx),
        "no object can be decomposed",
    ),
    "13 8193 primitives": (_scene_case(_many_primitives), "more than the 8192 sq2img renders"),
    "14 ANSI in a camera name": (_unknown_ansi_camera, "\\x1b[2J\\x1b[31mfront"),
}


@pytest.fixture
def context(rendered, tiny_pipeline_args, tiny_pipeline_dir):
    return {"image": rendered, "tiny": tiny_pipeline_args, "tiny_dir": tiny_pipeline_dir}


@pytest.mark.parametrize("case", list(CASES))
def test_every_case_is_one_line_exit_2_input_untouched_nothing_written(case, tmp_path, capsys, context):
    build, expected = CASES[case]
    argv = build(tmp_path, context)
    before = files_under(tmp_path)
    line = one_line_error(argv, capsys)
    assert expected in line
    assert "\x1b" not in line
    assert files_under(tmp_path) == before  # inputs untouched; nothing at all under the output folder


def test_5_a_utf8_byte_order_mark_is_accepted_and_bad_bytes_get_our_words(tmp_path, capsys):
    path = tmp_path / "bom.sq.json"
    path.write_bytes(b"\xef\xbb\xbf" + SCENE.read_bytes())
    assert main(["validate", str(path)]) == 0
    path.write_bytes(b'{"format": "\xff"}')
    line = one_line_error(["info", path], capsys)
    assert "not UTF-8 text (byte 12 cannot be decoded); save the scene file as UTF-8" in line


def test_5_validate_and_depth_agree_on_the_bounds(tmp_path, capsys):
    for index, change in enumerate([_up_along_view, _many_primitives, lambda d: _primitive(d, scale=[2e6, 1, 1])]):
        path = write_scene(tmp_path / f"s{index}.sq.json", change)
        assert main(["validate", str(path)]) == 2
        capsys.readouterr()
        one_line_error(["depth", path, "--gl", "raycast", "-o", tmp_path / "out"], capsys)
    path = write_scene(
        tmp_path / "edge.sq.json", lambda d: _primitive(d, scale=[1e6, 1e-6, 1], translation=[1e6, 0, 0])
    )
    assert main(["validate", str(path)]) == 0
    assert main(["depth", str(path), "--gl", "raycast", "--size", "32x32", "-o", str(tmp_path / "edge")]) == 0


def test_8_an_obj_with_vertices_and_no_faces_is_a_point_cloud(tmp_path):
    points = cloud()
    (tmp_path / "v.obj").write_text("".join(f"v {x} {y} {z}\n" for x, y, z in points))
    assert main(["decompose", str(tmp_path / "v.obj"), "-o", str(tmp_path / "v.sq.json"), "--device", "cpu"]) == 0


def _run_limited(argv, file_size_limit):
    """Run the CLI in a child process whose files may not grow past ``file_size_limit`` bytes (a full disk)."""
    import subprocess
    import sys

    code = (
        "import resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN);"
        f"resource.setrlimit(resource.RLIMIT_FSIZE, ({file_size_limit}, {file_size_limit}));"
        "from sq2img.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONDONTWRITEBYTECODE": "1"}
    return subprocess.run([sys.executable, "-c", code, *map(str, argv)], capture_output=True, text=True, env=env)


def test_9_a_full_disk_is_one_line_and_leaves_no_temporary_or_partial_file(tmp_path):
    done = _run_limited(["depth", SCENE, "--gl", "raycast", "--size", "64x64", "-o", tmp_path / "out"], 4000)
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "_depth.npy: cannot write (" in done.stderr
    left = [p.name for p in (tmp_path / "out").iterdir()]
    assert not any(".sq2img-tmp-" in name or name.endswith("_depth.npy") for name in left), left


def test_9_an_unwritable_folder_is_one_line(tmp_path, capsys):
    targets = [Path("/proc/sq2img-out")]  # unwritable even for root
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        targets.append(locked / "out")
    for target in targets:
        assert "cannot create the output folder" in one_line_error(
            ["depth", SCENE, "--gl", "raycast", "-o", target], capsys
        )
    line = one_line_error(["decompose", ROOT / "examples/point_clouds/armchair.ply", "-o", "/proc/x.sq.json"], capsys)
    assert "/proc/x.sq.json: cannot write (" in line


def test_10_outputs_get_the_umask_mode_and_stale_temporaries_go(tmp_path):
    import fcntl

    out = tmp_path / "out"
    out.mkdir()
    stale = out / ".living_room_front_control.png.sq2img-tmp-0123456789abcdef.png"
    stale.write_bytes(b"left by a killed run")
    live = out / ".other.png.sq2img-tmp-fedcba9876543210.png"
    live.write_bytes(b"being written by a live run")
    holder = os.open(live, os.O_RDONLY)
    fcntl.flock(holder, fcntl.LOCK_EX)
    previous = os.umask(0o027)
    try:
        assert (
            main(["depth", str(SCENE), "--camera", "front", "--gl", "raycast", "--size", "32x32", "-o", str(out)]) == 0
        )
    finally:
        os.umask(previous)
        os.close(holder)
    assert not stale.exists() and live.exists()
    modes = {p.name: p.stat().st_mode & 0o777 for p in out.iterdir() if not p.name.startswith(".")}
    assert modes and set(modes.values()) == {0o640}, modes
    assert ".sq2img.lock" not in {p.name for p in out.iterdir()}  # the lock goes with the run


def test_11_a_second_run_into_a_locked_folder_is_refused_naming_the_holder(tmp_path, capsys):
    import subprocess
    import sys

    out = tmp_path / "out"
    code = "import sys, time; from sq2img.io import output_folder\nwith output_folder(sys.argv[1]):\n"
    code += "    print('held', flush=True); time.sleep(60)\n"
    holder = subprocess.Popen(
        [sys.executable, "-c", code, str(out)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        line = one_line_error(["depth", SCENE, "--gl", "raycast", "-o", out], capsys)
        assert (
            line
            == f"sq2img: error: {out} is in use by another sq2img run (pid {holder.pid}); wait or choose another -o"
        )
        assert [p.name for p in out.iterdir()] == [".sq2img.lock"]
    finally:
        holder.kill()
        holder.wait()
    assert main(["depth", str(SCENE), "--gl", "raycast", "--size", "32x32", "-o", str(out)]) == 0  # free again


def test_12_objects_below_the_minimum_are_skipped_with_one_summary_line(tmp_path, capsys):
    points = np.concatenate([cloud(600), np.random.default_rng(1).normal(size=(3000, 3))])
    labels = np.concatenate([np.zeros(600, int), 1 + np.arange(3000) // 2])  # one table, 1500 two-point objects
    np.save(tmp_path / "p.npy", points)
    np.save(tmp_path / "l.npy", labels)
    argv = ["decompose", tmp_path / "p.npy", "--labels", tmp_path / "l.npy", "-o", tmp_path / "o.sq.json"]
    assert main([str(a) for a in [*argv, "--device", "cpu"]]) == 0
    out = capsys.readouterr().out
    assert out.count("skipped") == 1 and "skipped 1500 with fewer than 32 points of 1501 objects" in out


def test_13_many_primitives_show_a_meshing_bar(tmp_path, capsys):
    from sq2img.render import platform as gl_platform

    if gl_platform.bound_platform() is None and not gl_platform.gpu_egl_device_count():
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

    def spread(document):
        primitive = document["objects"][0]["primitives"][0]
        document["objects"][0]["primitives"] = [
            {**primitive, "translation": [0.01 * i, 0, 0], "scale": [0.05, 0.05, 0.05]} for i in range(600)
        ]

    path = write_scene(tmp_path / "many.sq.json", spread)
    assert main(["depth", str(path), "--camera", "front", "--size", "32x32", "-o", str(tmp_path / "out")]) == 0
    assert "meshing" in capsys.readouterr().err


def test_14_info_and_validate_escape_control_characters(tmp_path, capsys):
    def hostile(document):
        document["objects"][0]["id"] = "\x1b[31mred"
        document["objects"][0]["label"] = "\x1b]0;title\x07"
        document["prompt"] = "a room\x1b[2K"
        document["cameras"]["\x1b[1Afront"] = document["cameras"].pop("front")

    path = write_scene(tmp_path / "ansi.sq.json", hostile)
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and "\x07" not in out
    assert "\\x1b[31mred" in out and "\\x1b]0;title\\x07" in out and "a room\\x1b[2K" in out
    assert "camera \\x1b[1Afront" in out
    document = json.loads(path.read_text())
    document["objects"][0]["primitives"][0]["scale"][0] = -1
    document["cameras"]["\x1b[1Afront"]["fov_deg"] = 500
    path.write_text(json.dumps(document))
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "\x1b" not in err and "cameras.\\x1b[1Afront.fov_deg" in err


def test_10_a_terminated_run_leaves_no_temporary_file_and_frees_its_folder(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    argv = [
        "-m",
        "sq2img",
        "depth",
        str(SCENE),
        "--orbit",
        "200",
        "--size",
        "128x128",
        "--gl",
        "raycast",
        "-o",
        str(out),
    ]
    child = subprocess.Popen(
        [sys.executable, *argv], env={**os.environ, "PYTHONPATH": str(ROOT)}, stderr=subprocess.PIPE
    )
    deadline = time.monotonic() + 120
    while not (out.is_dir() and any(p.suffix == ".npy" for p in out.iterdir())) and time.monotonic() < deadline:
        time.sleep(0.05)
    child.send_signal(signal.SIGTERM)
    assert child.wait(timeout=60) == 128 + signal.SIGTERM
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no temporary file, no lock file


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["render", "x", "--seed", "9" * 5000], "argument --seed: invalid int value: '999"),
        (["depth"], "the following arguments are required: scene"),
        (["\x1b[2Jrm"], "invalid choice: '\\x1b[2Jrm'"),
    ],
)
def test_usage_errors_are_one_bounded_escaped_line(argv, expected, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1 and expected in err and len(err) < 400


# -- issue 29: batch, Ray, reproduce, edit and readers, as an attacker and a careless user ----------
def full_job(tiny_pipeline_dir, **changes):
    """A full job line (as ``--write-jobs`` writes it) of the tiny pipeline, with ``changes``."""
    from sq2img.views import plan

    (job,) = plan(
        SCENE,
        cameras=["front"],
        prompts=["a room"],
        seeds=[5],
        size="64x64",
        steps=2,
        model=str(tiny_pipeline_dir / "model"),
        controlnets={"depth": str(tiny_pipeline_dir / "controlnet")},
    )
    return {**job.to_dict(), **changes}


def write_jobs(path, *jobs, text=None):
    Path(path).write_text(text if text is not None else "".join(json.dumps(job) + "\n" for job in jobs))
    return Path(path)


@pytest.mark.parametrize("stem", ["/ABSOLUTE/victim", "../../escaped", "sub/x", "a\nb", "..", ""])
def test_29_1_a_full_jobs_stem_is_a_plain_name_inside_out(tmp_path, capsys, tiny_pipeline_dir, stem):
    victim = tmp_path / "victim_seed5.png"
    victim.write_bytes(b"keep me")
    stem = stem.replace("/ABSOLUTE", str(tmp_path))
    jobs = write_jobs(tmp_path / "jobs.jsonl", full_job(tiny_pipeline_dir, stem=stem))
    before = files_under(tmp_path)
    for extra in (["--dry-run"], ["--gl", "raycast", "--quiet"]):
        line = one_line_error(["batch", jobs, "-o", tmp_path / "out" / "deep", *extra], capsys)
        assert f"{jobs}:1: `stem`" in line and "must be a plain file name" in line, line
        assert "\n" not in line
    assert files_under(tmp_path) == before and not (tmp_path / "out").exists()


def test_29_1_images_are_only_saved_inside_their_folder(tmp_path, tiny_pipeline_dir):
    from sq2img.views import Job, save_images

    job = Job(**full_job(tiny_pipeline_dir))
    (tmp_path / "out").mkdir()
    with pytest.raises(Sq2imgError, match="not a plain file name"):
        save_images([Image.new("RGB", (8, 8))], job, tmp_path / "out", names=["../escaped.png"])
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["out"]


def test_29_2_the_local_ray_cluster_batch_starts_listens_on_loopback_only(tmp_path):
    """Every listening socket of the cluster the ray engine starts (GCS, raylet, agents, the workers) is on
    127.0.0.1: unauthenticated Ray runs code for whoever reaches it."""
    ray = pytest.importorskip("ray")
    psutil = pytest.importorskip("psutil")
    import ipaddress

    from sq2img.engines import EngineSettings, get_engine

    if ray.is_initialized():
        ray.shutdown()  # a cluster another test left: the engine must start its own
    engine = get_engine("ray", tmp_path / "out", EngineSettings(gl="raycast", threads=1, workers=1))
    try:
        ray.get([actor.__ray_ready__.remote() for actor in engine._actors], timeout=300)  # the worker is up
        me = psutil.Process()
        tree = {me.pid} | {child.pid for child in me.children(recursive=True)}
        listening = [
            (conn.laddr.ip, conn.laddr.port, psutil.Process(conn.pid).name())
            for conn in psutil.net_connections(kind="inet")
            if conn.status == psutil.CONN_LISTEN and conn.pid in tree
        ]
        names = {name for *_, name in listening}
        assert {"gcs_server", "raylet"} <= names and any("Worker" in name for name in names), listening
        for ip, port, name in listening:
            address = ipaddress.ip_address(ip)
            address = getattr(address, "ipv4_mapped", None) or address  # ::ffff:127.0.0.1 is loopback too
            assert address.is_loopback, f"{name} listens on {ip}:{port}"
    finally:
        engine.close()
    assert not ray.is_initialized()


def test_29_3_reproduce_never_opens_a_recorded_init_image_path(gallery, tmp_path, capsys, tiny_pipeline_args):
    """Whatever ``init_image.path`` names (an image, a text file, nothing, a FIFO that would hang a reader), the
    error is the same line: only the recorded name beside the image is looked at."""
    shutil.copy(gallery, tmp_path / "secret.png")
    (tmp_path / "notes.txt").write_text("not an image")
    os.mkfifo(tmp_path / "fifo")
    lines = set()
    for target in ("secret.png", "notes.txt", "missing.png", "fifo"):
        init = {"file": "photo.png", "path": str(tmp_path / target), "image_sha256": "0" * 64, "sha256": "0" * 64}
        crafted = craft(gallery, gallery.parent / "crafted.png", lambda r, init=init: _with_init(r, init))
        line = one_line_error(["reproduce", crafted, "-o", tmp_path / "again", *tiny_pipeline_args], capsys)
        lines.add(line.replace(str(crafted), "IMAGE"))
    assert len(lines) == 1 and "init image photo.png (img2img), which is not beside it" in lines.pop()
    assert not (tmp_path / "again").exists()


def _with_init(record, init):
    record["init_image"] = init
    record["options"]["strength"] = 0.5
    return record


@pytest.mark.parametrize("link", ["lnk", "steps"])
def test_29_4_edit_never_writes_through_a_symbolic_link_in_out(tmp_path, capsys, link):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / link).symlink_to(elsewhere, target_is_directory=True)
    (tmp_path / "e.sqe").write_text('save "lnk/x.sq.json"\nrender a\n' if link == "lnk" else "render a\n")
    argv = ["edit", SCENE, tmp_path / "e.sqe", "-o", out, "--depth-only", "--gl", "raycast"]
    line = one_line_error(argv, capsys)
    assert "resolves outside" in line and "refusing to write it" in line
    assert not list(elsewhere.iterdir()) and sorted(p.name for p in out.iterdir()) == [link]


@pytest.mark.parametrize("name", ["a\\nb.sq.json", "a\0b.sq.json", "sub\\t/x.sq.json"])
def test_29_4_and_13_a_saved_name_with_a_control_character_is_refused(tmp_path, capsys, name):
    (tmp_path / "e.sqe").write_text(f'save "{name}"\nrender a\n')
    argv = ["edit", SCENE, tmp_path / "e.sqe", "-o", tmp_path / "out", "--depth-only", "--gl", "raycast"]
    line = one_line_error(argv, capsys)
    assert "has a control character" in line and "e.sqe:1:" in line and "\0" not in line
    assert not (tmp_path / "out").exists()


def test_29_4_run_script_saves_only_inside_its_folder(tmp_path):
    from sq2img.edit import run_script
    from sq2img.scene import load_scene

    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "lnk").symlink_to(tmp_path, target_is_directory=True)
    with pytest.raises(Sq2imgError, match="resolves outside"):
        list(run_script(load_scene(SCENE), 'save "lnk/x.sq.json"\nrender a\n', outdir=tmp_path / "out"))
    assert not (tmp_path / "x.sq.json").exists()


def short_job(tiny_pipeline_dir, **values):
    """A short job line of the tiny pipeline at 64x64, 2 steps."""
    model, controlnet = str(tiny_pipeline_dir / "model"), str(tiny_pipeline_dir / "controlnet")
    base = {"scene": str(SCENE), "camera": "front", "prompt": "a room", "size": "64x64", "steps": 2}
    return {**base, "model": model, "controlnets": {"depth": controlnet}, **values}


BATCH = ["--gl", "raycast", "--quiet", "--threads", "1"]


def test_29_5_metadata_describes_every_image_after_runs_of_different_job_files(tmp_path, tiny_pipeline_dir):
    out = tmp_path / "out"
    first = write_jobs(tmp_path / "a.jsonl", short_job(tiny_pipeline_dir, seed=1), short_job(tiny_pipeline_dir, seed=2))
    second = write_jobs(tmp_path / "b.jsonl", short_job(tiny_pipeline_dir, seed=3))
    for jobs in (first, second, first):
        assert main([str(a) for a in ["batch", jobs, "-o", out, *BATCH]]) == 0
    rows = [json.loads(line) for line in (out / "metadata.jsonl").read_text().splitlines()]
    images = sorted(f"images/{p.name}" for p in (out / "images").iterdir())
    assert len(images) == 3 and [row["file_name"] for row in rows] == images
    assert {row["seed"] for row in rows} == {1, 2, 3}
    removed = next(row["file_name"] for row in rows if row["seed"] == 1)
    (out / removed).unlink()  # an image of the first file removed by hand: its row goes at the next run
    assert main([str(a) for a in ["batch", second, "-o", out, *BATCH]]) == 0
    rows = [json.loads(line)["file_name"] for line in (out / "metadata.jsonl").read_text().splitlines()]
    assert rows == [name for name in images if name != removed]


def test_29_6_two_jobs_writing_one_image_are_refused_naming_both_lines(tmp_path, capsys, tiny_pipeline_dir):
    one = full_job(tiny_pipeline_dir, stem="same")
    other = {**one, "prompt": "another room", "seed": 4, "num_images": 2}  # images same_seed4 and same_seed5
    jobs = write_jobs(tmp_path / "jobs.jsonl", one, one, other)  # a repeated job is one job, not a clash
    line = one_line_error(["batch", jobs, "-o", tmp_path / "out", "--dry-run"], capsys)
    assert line.endswith(
        f"{jobs}:1: writes images/same_seed5.png as line 3 does, with other values; give one of them another `stem`"
    ), line
    apart = write_jobs(tmp_path / "apart.jsonl", one, {**other, "seed": 6})
    assert main(["batch", str(apart), "-o", str(tmp_path / "out"), "--dry-run"]) == 0


def test_29_7_inputs_are_never_outputs(tmp_path, capsys, tiny_pipeline_dir):
    jobs = write_jobs(tmp_path / "jobs.jsonl", short_job(tiny_pipeline_dir, seed=1))
    scene = shutil.copy(SCENE, tmp_path / "room.sq.json")
    own_scene = write_jobs(tmp_path / "own.jsonl", short_job(tiny_pipeline_dir, scene="room.sq.json"))
    out = tmp_path / "out"
    for job_file, target, message in [
        (jobs, jobs, "is the job file and would be overwritten; choose another --write-jobs file"),
        (own_scene, scene, "is the scene file and would be overwritten"),
        (jobs, out / "metadata.jsonl", "is one of the files a batch into"),
    ]:
        before = files_under(tmp_path)
        line = one_line_error(["batch", job_file, "-o", out, "--dry-run", "--write-jobs", target], capsys)
        assert message in line and files_under(tmp_path) == before
    out.mkdir()
    for name in ("metadata.jsonl", "failed.jsonl"):
        inside = shutil.copy(jobs, out / name)
        before = files_under(tmp_path)
        line = one_line_error(["batch", inside, "-o", out, *BATCH], capsys)
        assert "the job file is one of the files a batch into" in line and "move it out" in line
        assert files_under(tmp_path) == before
        Path(inside).unlink()


def test_29_8_units_replace_the_controlnet_saved_in_a_pipeline_folder(tmp_path, tiny_pipeline_dir, capsys):
    from diffusers import ControlNetModel, StableDiffusionControlNetPipeline

    from sq2img.generation.models import library_reason

    saved = tmp_path / "controlnet_pipeline"
    controlnet = ControlNetModel.from_pretrained(tiny_pipeline_dir / "controlnet")
    pipeline = StableDiffusionControlNetPipeline.from_pretrained(tiny_pipeline_dir / "model", controlnet=controlnet)
    pipeline.save_pretrained(saved, safe_serialization=True)
    units = ["--condition", f"depth={tiny_pipeline_dir / 'controlnet'}:1.0"]
    units += ["--condition", f"seg={tiny_pipeline_dir / 'controlnet_seg'}:0.5"]
    images = []
    for model in (saved, tiny_pipeline_dir / "model"):
        out = tmp_path / model.name
        argv = ["render", SCENE, "--camera", "front", "-o", out, *TINY, "--model", model, *units]
        assert main([str(a) for a in argv]) == 0, capsys.readouterr().err
        with Image.open(out / "living_room_front_seed1234.png") as image:
            images.append(np.asarray(image.convert("RGB")))
    assert np.array_equal(*images)  # the two units, not the folder's own ControlNet
    listing = "[ControlNetModel(\n  (conv_in): Conv2d(4, 8)\n)] is of type: <class 'list'>, but should be <class 'X'>"
    assert library_reason(ValueError(listing)) == "a component is of type: <class 'list'>, but should be <class 'X'>"


def _many_instances(tmp, count=600, each=40):
    """A cloud of ``count`` separate instances of ``each`` points (a labelled scan too many to decompose)."""
    rng = np.random.default_rng(0)
    centres = np.repeat(np.arange(count)[:, None] * [3.0, 0, 0], each, axis=0)
    points = centres + rng.normal(size=(count * each, 3)) * 0.3
    labels = np.repeat(np.arange(count), each)
    np.savez(tmp / "many.npz", points=points, labels=labels)
    np.save(tmp / "points.npy", points)
    np.save(tmp / "labels.npy", labels)
    return tmp / "many.npz"


def test_29_9_the_number_of_objects_is_bounded_before_any_fit(tmp_path, capsys):
    from sq2img.app.uploads import decompose_file
    from sq2img.limits import MAX_OBJECTS

    own = _many_instances(tmp_path)
    for extra in ([own], [tmp_path / "points.npy", "--labels", tmp_path / "labels.npy"]):
        argv = ["decompose", *extra, "-o", tmp_path / "o.sq.json", "--device", "cpu"]
        line = one_line_error(argv, capsys)
        assert f"600 objects to decompose, more than the {MAX_OBJECTS} sq2img fits in one run" in line
    with pytest.raises(Sq2imgError, match="600 objects to decompose"):
        decompose_file(own)  # the app's upload
    assert not (tmp_path / "o.sq.json").exists()


def test_29_10_a_dry_run_counts_the_grid_before_building_it_and_bounds_prompts(tmp_path, capsys):
    from sq2img.limits import MAX_PROMPT_CHARS

    seeds = list(range(6000))
    sweep = tmp_path / "huge.toml"
    sweep.write_text(f'scenes = ["{SCENE}"]\nprompts = {json.dumps([f"p{i}" for i in range(6000)])}\nseeds = {seeds}\n')
    line = one_line_error(["batch", sweep, "-o", tmp_path / "out", "--dry-run"], capsys)
    assert "the grid makes 36000000 jobs, more than the 1000000 a job file may make" in line
    orbit = write_jobs(tmp_path / "orbit.jsonl", {"scene": str(SCENE), "camera": "orbit 300", "seeds": seeds})
    assert "the grid makes 1800000 jobs" in one_line_error(["batch", orbit, "-o", tmp_path / "o", "--dry-run"], capsys)
    long = "a room " * (MAX_PROMPT_CHARS // 7 + 1)
    for key in ("prompt", "negative_prompt"):
        jobs = write_jobs(tmp_path / "long.jsonl", {"scene": str(SCENE), key: long})
        line = one_line_error(["batch", jobs, "-o", tmp_path / "out", "--dry-run"], capsys)
        assert f"`{key}` has {len(long)} characters, more than the {MAX_PROMPT_CHARS} sq2img reads" in line, line
    assert not (tmp_path / "out").exists()


def _special_file_cases():
    scene = ["--gl", "raycast"]
    return {
        "validate": lambda f, tmp: ["validate", f],
        "info": lambda f, tmp: ["info", f],
        "edit script": lambda f, tmp: ["edit", SCENE, f, "-o", tmp / "out", "--depth-only", *scene],
        "seg map": lambda f, tmp: ["depth", SCENE, "--seg-map", f, "-o", tmp / "out", *scene],
        "decompose": lambda f, tmp: ["decompose", f, "-o", tmp / "out" / "o.sq.json"],
        "labels": lambda f, tmp: [
            "decompose",
            SCENE.parent / "point_clouds/armchair.ply",
            "--labels",
            f,
            "-o",
            tmp / "o",
        ],
        "job file": lambda f, tmp: ["batch", f, "-o", tmp / "out", "--dry-run"],
        "reproduce": lambda f, tmp: ["reproduce", f, "-o", tmp / "out"],
        "init image": lambda f, tmp: ["render", SCENE, "--init-image", f, "-o", tmp / "out", *scene],
    }


@pytest.mark.parametrize("kind", ["/dev/zero", "fifo", "folder"])
@pytest.mark.parametrize("reader", list(_special_file_cases()))
def test_29_11_readers_refuse_anything_but_a_regular_file(tmp_path, capsys, reader, kind):
    special = {"fifo": tmp_path / "in.jsonl", "folder": tmp_path / "dir.jsonl"}.get(kind, Path(kind))
    if kind == "fifo":
        os.mkfifo(special)  # a reader that opens it would hang the test
    elif kind == "folder":
        special.mkdir()
    argv = _special_file_cases()[reader](special, tmp_path)
    status = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert status == 2 and "not a regular file" in err and "Traceback" not in err, err
    assert not files_under(tmp_path / "out") and not (tmp_path / "o").exists()


def test_29_11_every_file_read_is_capped(tmp_path, capsys, monkeypatch):
    from sq2img import limits
    from sq2img.io import read_input
    from sq2img.render.segmentation import load_seg_map

    monkeypatch.setattr(limits, "MAX_TEXT_FILE_BYTES", 1000)
    line = one_line_error(["info", SCENE], capsys)
    assert f"the scene file is {SCENE.stat().st_size} bytes, more than the 1000 bytes sq2img reads" in line
    seg = tmp_path / "seg.json"
    seg.write_text(json.dumps({"a" * 2000: "wall"}))
    with pytest.raises(Sq2imgError, match="the seg map file is 2012 bytes, more than the 1000 bytes"):
        load_seg_map(seg)
    with pytest.raises(Sq2imgError, match="the job file is 11 bytes, more than the 10 bytes"):
        read_input(write_jobs(tmp_path / "j.jsonl", text="0123456789\n"), "job file", 10)
    assert limits.MAX_JOB_FILE_BYTES and limits.MAX_IMAGE_FILE_BYTES and limits.MAX_POINTS_FILE_BYTES


def test_29_12_caption_wrapping_is_linear_in_a_long_word():
    """A 20000-character word costs a few thousand measurements (it used to be cubic: 2000 characters, > 120 s)."""
    from PIL import ImageFont

    from sq2img.edit.sheet import _caption_lines

    font = ImageFont.load_default()
    calls = []
    measure = font.getlength
    counting = type("Counting", (), {"getlength": lambda self, text: calls.append(len(text)) or measure(text)})()
    word = "(a" * 10000
    lines = _caption_lines([word, "short words wrap as before"], counting, 256)
    assert sum(calls) < 100 * len(word) and len(lines) <= 12  # characters measured: linear, not cubic
    pieces = [line for line in lines if not line.startswith("...")]
    assert all(measure(line) <= 256 for line in pieces) and word.startswith("".join(pieces[:3]))


def test_29_12_prompt_nesting_is_bounded_before_any_work(tmp_path, capsys):
    from sq2img.generation.prompts import parse_weights
    from sq2img.limits import MAX_PROMPT_NESTING

    assert parse_weights("(" * MAX_PROMPT_NESTING + "x" + ")" * MAX_PROMPT_NESTING)[0][0] == "x"
    with pytest.raises(Sq2imgError, match=f"nests brackets more than {MAX_PROMPT_NESTING} deep"):
        parse_weights("(a" * 100000 + ")" * 100000)
    jobs = write_jobs(tmp_path / "jobs.jsonl", {"scene": str(SCENE), "prompt": "[(" * 40 + "room"})
    line = one_line_error(["batch", jobs, "-o", tmp_path / "out", "--dry-run"], capsys)
    assert f"nests brackets more than {MAX_PROMPT_NESTING} deep" in line and f"{jobs}:1:" in line


def _nan_fov(record):
    return {**record, "camera_record": {**record["camera_record"], "fov_deg": float("nan")}}


def _camera_value(key, value):
    return lambda record: {**record, "camera_record": {**record["camera_record"], key: value}}


BATCH_LINES = {
    "10000-digit integer": ('{"scene": "SCENE", "seed": ' + "9" * 10000 + "}", "a 10000-digit integer"),
    "100k-deep nesting": ("[" * 100000 + "]" * 100000, "JSON nested too deeply to be a job"),
    "size 64": ('{"scene": "SCENE", "size": 64}', 'size must be "WxH" or [width, height], got 64'),
    "style 5": ('{"scene": "SCENE", "style": 5}', "`style` must be a preset's name, got int 5"),
    "orbit of 5000 digits": ('{"scene": "SCENE", "camera": "orbit ' + "9" * 5000 + '"}', "needs a whole number"),
}
FULL_JOBS = {
    "NaN fov": (_nan_fov, "camera_record.fov_deg: must be a finite number"),
    "position 1e308": (_camera_value("position", [1e308, 0, 0]), "camera_record.position[0]: must be <= 1e+06"),
    "two-number position": (_camera_value("position", [1, 2]), "camera_record.position: must be a list of 3 numbers"),
    "width '64'": (_camera_value("width", "64"), "camera_record.width: must be an integer, got '64'"),
    "negative_prompt 5": (lambda r: {**r, "negative_prompt": 5}, "`negative_prompt` must be"),
    "style [1]": (lambda r: {**r, "style": [1]}, "`style` must be a style preset's name or null, got list"),
    "unknown style": (lambda r: {**r, "style": "no_such_style"}, "unknown style 'no_such_style'"),
}


@pytest.mark.parametrize("case", list(BATCH_LINES) + list(FULL_JOBS))
def test_29_13_batch_dry_run_problems_are_one_line(tmp_path, capsys, tiny_pipeline_dir, case):
    if case in BATCH_LINES:
        text, expected = BATCH_LINES[case]
        jobs = write_jobs(tmp_path / "jobs.jsonl", text=text.replace("SCENE", str(SCENE)) + "\n")
    else:
        change, expected = FULL_JOBS[case]
        record = json.loads(json.dumps(full_job(tiny_pipeline_dir)))
        jobs = tmp_path / "jobs.jsonl"
        jobs.write_text(json.dumps(change(record), allow_nan=True) + "\n")
    line = one_line_error(["batch", jobs, "-o", tmp_path / "out", "--dry-run"], capsys)
    assert f"{jobs}:1: " in line and expected in line and len(line) < 400, line


def test_29_13_toml_sweeps_and_seg_maps_too(tmp_path, capsys):
    sweep = tmp_path / "deep.toml"
    sweep.write_text("a = " + "[" * 100000 + "]" * 100000 + "\n")
    assert "TOML nested too deeply" in one_line_error(["batch", sweep, "-o", tmp_path / "out", "--dry-run"], capsys)
    for name, text, expected in [
        ("deep.json", '{"labels": ' + "[" * 100000 + "]" * 100000 + "}", "JSON nested too deeply to be a seg map"),
        ("big.json", '{"labels": {"a": ' + "9" * 10000 + "}}", "a 10000-digit integer; seg map numbers"),
    ]:
        (tmp_path / name).write_text(text)
        argv = ["depth", SCENE, "--seg-map", tmp_path / name, "--gl", "raycast", "-o", tmp_path / "out"]
        assert expected in one_line_error(argv, capsys)
    assert not files_under(tmp_path / "out")


def test_29_13_a_failing_jobs_line_escapes_control_characters(tmp_path, capsys, tiny_pipeline_dir):
    hostile = short_job(tiny_pipeline_dir, model=str(tmp_path / "\x1b[31mno_such_model"))
    jobs = write_jobs(tmp_path / "jobs.jsonl", hostile)
    for quiet in ([], ["--quiet"]):
        out = tmp_path / f"out{len(quiet)}"
        assert main([str(a) for a in ["batch", jobs, "-o", out, "--gl", "raycast", "--threads", "1", *quiet]]) == 1
        captured = capsys.readouterr()
        shown = captured.out + captured.err
        assert "\x1b" not in shown and "\\x1b[31mno_such_model" in shown and "failed:" in shown
        (failed,) = [json.loads(line) for line in (out / "failed.jsonl").read_text().splitlines()]
        assert failed["line"] == 1 and "\x1b" not in failed["error"]
