import json
import subprocess
import sys

from sq2img.cli import main

GOOD = {
    "format": "sq2img.scene",
    "version": 1,
    "objects": [
        {
            "id": "ball",
            "label": "ball",
            "primitives": [{"scale": [0.5, 0.5, 0.5], "exponents": [1, 1], "translation": [0, 0, 0.5]}],
        }
    ],
    "cameras": {"front": {"position": [0, -3, 1], "look_at": [0, 0, 0.5]}},
}


def write(path, doc):
    path.write_text(json.dumps(doc))
    return str(path)


def test_info(tmp_path, capsys):
    assert main(["info", write(tmp_path / "a.sq.json", GOOD)]) == 0
    out = capsys.readouterr().out
    assert "1 objects, 1 primitives" in out and "ball" in out and "camera front" in out
    assert "bounds: min (-0.500, -0.500, 0.000) max (0.500, 0.500, 1.000)" in out


def test_validate_lists_every_problem_and_exits_2(tmp_path, capsys):
    bad = json.loads(json.dumps(GOOD))
    bad["objects"][0]["primitives"][0]["scale"][1] = -0.2
    bad["objects"][0]["primitives"][0]["exponents"] = [1, 9]
    good_path, bad_path = write(tmp_path / "good.sq.json", GOOD), write(tmp_path / "bad.sq.json", bad)
    before = (tmp_path / "bad.sq.json").read_bytes()
    assert main(["validate", good_path, bad_path]) == 2
    captured = capsys.readouterr()
    assert f"{good_path}: ok" in captured.out
    assert captured.err.splitlines() == [
        f"{bad_path}: objects[0].primitives[0].scale[1]: must be >= 1e-06, got -0.2",
        f"{bad_path}: objects[0].primitives[0].exponents[1]: must be in [0.02, 4], got 9",
    ]
    assert (tmp_path / "bad.sq.json").read_bytes() == before
    assert main(["validate", good_path]) == 0


def test_user_error_is_one_line_without_traceback(tmp_path):
    missing = str(tmp_path / "nope.sq.json")
    run = subprocess.run([sys.executable, "-m", "sq2img", "info", missing], capture_output=True, text=True)
    assert run.returncode == 2
    assert run.stderr == f"sq2img: error: {missing}: no such file\n"
    debug = subprocess.run([sys.executable, "-m", "sq2img", "--debug", "info", missing], capture_output=True, text=True)
    assert "Traceback" in debug.stderr
    after = subprocess.run([sys.executable, "-m", "sq2img", "info", missing, "--debug"], capture_output=True, text=True)
    assert "Traceback" in after.stderr


def test_an_unknown_option_is_reported_by_its_subcommand_with_a_guess(tmp_path, capsys):
    import pytest

    scene = write(tmp_path / "a.sq.json", GOOD)
    with pytest.raises(SystemExit) as exit:
        main(["render", scene, "--stpes", "3"])
    assert exit.value.code == 2
    assert capsys.readouterr().err == (
        "sq2img render: error: unrecognized arguments: --stpes 3 (did you mean --steps?) (see sq2img render --help)\n"
    )


def test_edit_offers_only_the_view_options_it_accepts(tmp_path, capsys):
    import pytest

    with pytest.raises(SystemExit):
        main(["edit", "--help"])
    usage = capsys.readouterr().out
    assert "--camera" in usage and "--view" in usage
    assert "--all-cameras" not in usage and "--orbit" not in usage
    with pytest.raises(SystemExit) as exit:
        main(["edit", write(tmp_path / "a.sq.json", GOOD), "s.sqe", "-o", str(tmp_path / "out"), "--orbit", "4"])
    assert exit.value.code == 2 and "sq2img edit: error: unrecognized arguments: --orbit 4" in capsys.readouterr().err


def test_gpu_options_on_a_cpu_machine_fail_before_anything_is_written(tmp_path, capsys, monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: False)
    scene = write(tmp_path / "a.sq.json", GOOD)
    (tmp_path / "s.sqe").write_text("render one\n")
    expected = {
        "--device cuda": "--device cuda: no CUDA GPU is visible to torch",
        "--dtype fp16": "--dtype fp16 is not supported on the CPU",
        "--cpu-offload": "--cpu-offload moves models to a GPU while they run; it needs --device cuda",
    }
    for option, message in expected.items():
        for command in (["render", scene], ["edit", scene, str(tmp_path / "s.sqe")]):
            out = tmp_path / "out"
            assert main([*command, "-o", str(out), "--prompt", "a ball", "--gl", "raycast", *option.split()]) == 2
            assert message in capsys.readouterr().err
            assert not out.exists()
        (tmp_path / "jobs.jsonl").write_text(json.dumps({"scene": "a.sq.json", "prompt": "a ball"}) + "\n")
        assert main(["batch", str(tmp_path / "jobs.jsonl"), "-o", str(out), "--gl", "raycast", *option.split()]) == 2
        assert message in capsys.readouterr().err and not out.exists()


def test_validate_physical_warns_and_strict_physics_fails(tmp_path, capsys):
    doc = json.loads(json.dumps(GOOD))
    floor = {"scale": [2, 2, 0.05], "exponents": [0.1, 0.1], "translation": [0, 0, -0.05]}
    lamp = {"scale": [0.2, 0.2, 0.2], "exponents": [1, 1], "translation": [1.2, 0, 0.7]}
    doc["objects"] += [
        {"id": "floor", "label": "floor", "primitives": [floor]},
        {"id": "lamp", "primitives": [lamp]},
        {"id": "sign", "mount": "wall", "primitives": [dict(lamp, translation=[-1.2, 0, 1.5])]},
    ]
    path = write(tmp_path / "room.sq.json", doc)
    assert main(["validate", path]) == 0  # the format only
    capsys.readouterr()
    assert main(["validate", "--physical", path]) == 0
    captured = capsys.readouterr()
    assert captured.out == f"{path}: ok (4 objects, 1 cameras; 1 physics warnings)\n"
    assert captured.err.splitlines() == [
        f"{path}: warning: lamp floats 50.0 cm above 'floor' (more than the 1.0 cm tolerance); drop it,"
        ' or give it "mount": "wall" or "ceiling" if it hangs'
    ]
    assert main(["validate", "--physical", "--float-tolerance", "0.6", path]) == 0
    assert "warning" not in capsys.readouterr().err
    assert main(["validate", "--physical", "--strict-physics", path]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.startswith(f"{path}: lamp floats 50.0 cm above 'floor'")
    assert main(["validate", "--physical", "--contact-tolerance", "-1", path]) == 2
    assert (
        capsys.readouterr().err
        == "sq2img: error: --contact-tolerance must be a number of metres in [0, 10], got -1.0\n"
    )


def test_validate_refuses_an_unknown_mount_with_its_path(tmp_path, capsys):
    doc = json.loads(json.dumps(GOOD))
    doc["objects"][0]["mount"] = "roof"
    path = write(tmp_path / "bad.sq.json", doc)
    assert main(["validate", path]) == 2
    assert capsys.readouterr().err == (
        f'{path}: objects[0].mount: must be one of "floor", "wall", "ceiling", got \'roof\'\n'
    )
