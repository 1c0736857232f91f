"""Each command imports only what it needs (start-up time): checked on sys.modules in a fresh Python."""

import json
import subprocess
import sys

import pytest

# Runs the CLI in-process, then prints the top-level packages (and sq2img modules) it imported.
_PROBE = """
import json, sys
from sq2img import cli
status = cli.main(sys.argv[1:])
names = {m.split(".")[0] for m in sys.modules} | {m for m in sys.modules if m.startswith("sq2img.")}
print(json.dumps({"status": status, "modules": sorted(names)}))
"""

MODEL_STACK = {"diffusers", "transformers", "sklearn", "accelerate"}
SCENE = {
    "format": "sq2img.scene",
    "version": 1,
    "objects": [
        {
            "id": "ball",
            "label": "ball",
            "primitives": [{"scale": [0.5, 0.5, 0.5], "exponents": [1, 1], "translation": [0, 0, 0]}],
        }
    ],
    "cameras": {"front": {"position": [0, -3, 1], "look_at": [0, 0, 0], "width": 32, "height": 32}},
}


def _imported(argv, tmp_path):
    run = subprocess.run(
        [sys.executable, "-c", _PROBE, *argv], capture_output=True, text=True, cwd=tmp_path, timeout=300
    )
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["status"] == 0, run.stderr
    return set(report["modules"])


@pytest.fixture
def scene_file(tmp_path):
    path = tmp_path / "ball.sq.json"
    path.write_text(json.dumps(SCENE))
    return str(path)


@pytest.mark.parametrize(
    "argv",
    [["info", "SCENE"], ["validate", "SCENE"], ["export", "SCENE", "ball.glb"]],
    ids=["info", "validate", "export"],
)
def test_scene_commands_import_no_torch_and_no_model_stack(argv, scene_file, tmp_path):
    modules = _imported([scene_file if a == "SCENE" else a for a in argv], tmp_path)
    assert not modules & (MODEL_STACK | {"torch", "safetensors", "gradio"})
    assert not any(m.startswith("sq2img.decompose") for m in modules)
    higher = ("sq2img.generation", "sq2img.edit", "sq2img.app.", "sq2img.views", "sq2img.reproduce")
    assert not [m for m in modules if m.startswith(higher)]  # the parser's modules load no command's stack


def test_depth_imports_no_model_code(scene_file, tmp_path):
    modules = _imported(["depth", scene_file, "-o", "out"], tmp_path)
    assert not modules & MODEL_STACK
    assert not any(m.startswith("sq2img.decompose") for m in modules)


def test_decompose_imports_no_diffusion_stack(tmp_path):
    import numpy as np

    rng = np.random.default_rng(0)
    np.save(tmp_path / "cloud.npy", rng.normal(size=(500, 3)))
    modules = _imported(["decompose", "cloud.npy", "-o", "cloud.sq.json", "--no-refine"], tmp_path)
    assert not modules & {"diffusers", "transformers", "accelerate"}
    assert "sklearn" not in modules  # network only: no k-means starts


def test_decompose_of_a_ply_point_cloud_imports_no_trimesh(tmp_path):
    import numpy as np

    # A point-only binary PLY (as scanners write) is read by numpy: trimesh + scipy cost 0.6 s to import.
    points = np.random.default_rng(0).normal(size=(500, 3)).astype("<f4")
    header = "ply\nformat binary_little_endian 1.0\nelement vertex 500\n"
    header += "property float x\nproperty float y\nproperty float z\nend_header\n"
    (tmp_path / "cloud.ply").write_bytes(header.encode() + points.tobytes())
    modules = _imported(["decompose", "cloud.ply", "-o", "cloud.sq.json", "--no-refine"], tmp_path)
    assert "trimesh" not in modules
    assert not modules & {"diffusers", "transformers", "accelerate", "sklearn"}


def test_import_sq2img_is_cheap_and_gives_the_main_names_lazily():
    probe = (
        "import json, sys, sq2img\n"
        "before = sorted(m for m in sys.modules if m.startswith('sq2img') or m.split('.')[0] in ('torch', 'numpy'))\n"
        "names = dir(sq2img)\n"
        "scene = sq2img.Scene\n"
        "torch = 'torch' in sys.modules\n"
        "print(json.dumps({'before': before, 'names': names, 'scene': scene.__module__, 'torch': torch}))"
    )
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert report["before"] == ["sq2img", "sq2img.version"]  # nothing but the version until a name is used
    assert {"Scene", "Camera", "load_scene", "decompose_object", "Renderer", "Generator", "run_script"} <= set(
        report["names"]
    )
    assert report["scene"] == "sq2img.scene" and not report["torch"]  # the core needs no torch


def test_every_top_level_name_resolves_to_its_module():
    import sq2img

    for name in sq2img.__all__:
        value = getattr(sq2img, name)
        assert value is not None
    assert sq2img.superquadric.__name__ == "sq2img.superquadric"
    assert sq2img.decompose_scan is sq2img.decompose.decompose_scan
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        _ = sq2img.nothing
