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
