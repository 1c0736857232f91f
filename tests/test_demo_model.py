"""`sq2img demo-model`: the tiny random pipeline offered to users, labelled as noise; missing local model paths."""

import json
from pathlib import Path

import pytest

from sq2img.cli import main
from sq2img.generation.demo_model import DEMO_MARK, FOLDERS, is_complete_demo_model

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "examples" / "living_room.sq.json"
pytestmark = pytest.mark.usefixtures("single_torch_thread")
TINY = ["--gl", "raycast", "--size", "64x64", "--steps", "2", "--quiet"]


@pytest.fixture(scope="module")
def demo_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demo") / "demo-model"
    assert main(["demo-model", str(folder)]) == 0
    return folder


def test_demo_model_is_written_whole_and_labelled(demo_folder, capsys):
    assert is_complete_demo_model(demo_folder)
    for name in FOLDERS:
        assert "draws noise" in json.loads((demo_folder / name / DEMO_MARK).read_text())["warning"]
        assert list((demo_folder / name).rglob("*.safetensors"))  # safetensors only
        assert not list((demo_folder / name).rglob("*.bin"))
    assert "this model draws noise" in (demo_folder / "README.md").read_text()
    assert not [path for path in demo_folder.parent.iterdir() if ".sq2img-tmp-" in path.name]
    assert main(["demo-model", str(demo_folder)]) == 0  # already there: left as it is
    assert "already there" in capsys.readouterr().out


def test_demo_model_refuses_a_folder_with_other_files(tmp_path, capsys):
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "notes.txt").write_text("mine")
    assert main(["demo-model", str(tmp_path / "taken")]) == 2
    assert "exists and is not an empty folder" in capsys.readouterr().err
    assert [path.name for path in (tmp_path / "taken").iterdir()] == ["notes.txt"]


def test_every_image_of_the_demo_model_says_it_is_noise(demo_folder, tmp_path, capfd):
    model = ["--model", str(demo_folder / "model"), "--controlnet", str(demo_folder / "controlnet")]
    out = tmp_path / "out"
    argv = ["render", str(SCENE), "-o", str(out), *TINY, *model, "--camera", "front", "--camera", "corner"]
    assert main([*argv, "--num-images", "2"]) == 0
    warnings = [line for line in capfd.readouterr().err.splitlines() if "this model draws noise" in line]
    assert len(warnings) == 4 == len(list(out.glob("*_seed*.png")))  # one line per image, not folded into one


@pytest.mark.parametrize("given", ["./no-such-model", "~/no-such.safetensors", "models/sd/none"])
def test_a_missing_local_model_path_says_no_such_file(given, tmp_path, capsys, tiny_pipeline_args):
    out = tmp_path / "out"
    assert main(["render", str(SCENE), "-o", str(out), *TINY, "--model", given]) == 2
    err = capsys.readouterr().err
    assert f"no such file or folder: {given} (--model)" in err and "Hugging Face" not in err, err
    model = tiny_pipeline_args[:2]
    assert main(["render", str(SCENE), "-o", str(out), *TINY, *model, "--controlnet", given]) == 2
    assert f"no such file or folder: {given} (--controlnet)" in capsys.readouterr().err
    assert not out.exists()
