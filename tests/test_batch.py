"""`sq2img batch`: job files checked whole, a 6-job sweep into the dataset layout, resume, failures, Ray."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_batch_close
from PIL import Image

from sq2img.batch import read_jobs
from sq2img.cli import main
from sq2img.errors import Sq2imgError
from sq2img.views import Job, plan

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "examples" / "living_room.sq.json"
pytestmark = pytest.mark.usefixtures("single_torch_thread")
RUN = ["--gl", "raycast", "--quiet", "--threads", "1"]


def sweep(folder, tiny_pipeline_dir, steps=2, cameras=("front", "orbit 2"), seeds=(0, 1), **extra):
    """A TOML sweep: 1 scene x 3 views x 2 seeds = 6 jobs at 64x64 on the tiny pipeline."""
    lines = [
        f'scenes = ["{SCENE}"]',
        f"cameras = {json.dumps(list(cameras))}",
        'prompts = ["a cosy room"]',
        f"seeds = {json.dumps(list(seeds))}",
        'size = "64x64"',
        f"steps = {steps}",
        f'model = "{tiny_pipeline_dir / "model"}"',
        f'controlnets = {{ depth = "{tiny_pipeline_dir / "controlnet"}" }}',
        *(f"{key} = {json.dumps(value)}" for key, value in extra.items()),
    ]
    path = folder / "sweep.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def pixels(path):
    with Image.open(path) as image:
        return np.asarray(image.convert("RGB"))


def temporaries(folder):
    return [path for path in Path(folder).rglob("*") if ".sq2img-tmp-" in path.name]


def test_job_round_trip_and_hash(tiny_pipeline_dir, tmp_path):
    jobs = plan(SCENE, cameras=["front", "orbit 2"], prompts=["a"], seeds=[0, 1], size="64x64", steps=2)
    assert len(jobs) == 6 and len({job.hash for job in jobs}) == 6
    again = Job.from_dict(json.loads(json.dumps(jobs[0].to_dict())))
    assert again == jobs[0] and again.hash == jobs[0].hash
    moved = Job.from_dict({**jobs[0].to_dict(), "scene": "elsewhere/living_room.sq.json"})
    assert moved.hash == jobs[0].hash  # named by content, not by where the scene lies
    assert Job.from_dict({**jobs[0].to_dict(), "seed": 9}).hash != jobs[0].hash


def test_per_unit_guidance_windows_and_unchanged_names_without_them():
    from sq2img.generation.options import ControlUnit, ModelSpec, SamplingOptions
    from sq2img.views import job_fields

    (job,) = plan(
        SCENE,
        cameras=["front"],
        prompts=["a"],
        seeds=[0],
        size="64x64",
        steps=2,
        conditions=[{"depth": 1.0, "seg": 0.5}],
    )
    assert job.control_windows == {}
    assert job.hash == "7adde9ae7892d2457227a4dd7943bbd7d7cc6e1f01528da366f7d50500f6d26a"  # as before windows per unit
    units = (ControlUnit("depth", None, 1.0, 0.0, 1.0), ControlUnit("seg", None, 0.5, 0.2, 0.6))
    fields = job_fields(ModelSpec(), units, SamplingOptions(prompt="a", seed=0, steps=2))
    assert fields["control_windows"] == {"seg": [0.2, 0.6]}
    windowed = Job.from_dict({**job.to_dict(), "control_windows": fields["control_windows"]})
    assert [(unit.start, unit.end) for unit in windowed.units()] == [(0.0, 1.0), (0.2, 0.6)]
    assert windowed.hash != job.hash and Job.from_dict(json.loads(json.dumps(windowed.to_dict()))) == windowed
    with pytest.raises(Sq2imgError, match="control_windows"):
        Job.from_dict({**job.to_dict(), "control_windows": {"normal": [0.0, 0.5]}})
    with pytest.raises(Sq2imgError, match="control_start"):
        Job.from_dict({**job.to_dict(), "control_windows": {"seg": [0.7, 0.2]}})


def test_sweep_dataset_then_rerun_skips_all(tiny_pipeline_dir, tmp_path, capsys):
    jobs_file, out = sweep(tmp_path, tiny_pipeline_dir), tmp_path / "out"
    assert main(["batch", str(jobs_file), "-o", str(out), "--dry-run"]) == 0
    assert "6 jobs, 6 images" in capsys.readouterr().out and not out.exists()
    assert main(["batch", str(jobs_file), "-o", str(out), *RUN]) == 0
    assert "6 done, 0 skipped, 0 failed" in capsys.readouterr().out
    images = sorted((out / "images").glob("*.png"))
    assert len(images) == 6 and all(Image.open(path).size == (64, 64) for path in images)
    for folder in ("depth16", "control", "normal", "seg", "instances"):
        assert len(list((out / "conditions" / folder).glob("*.png"))) == 3  # one per view
    rows = [json.loads(line) for line in (out / "metadata.jsonl").read_text().splitlines()]
    assert sorted(row["file_name"] for row in rows) == sorted(f"images/{path.name}" for path in images)
    assert {row["seed"] for row in rows} == {0, 1} and {row["camera"] for row in rows} >= {"front", "orbit_00"}
    assert all(row["labels"] and len(row["K"]) == 3 and (out / row["control_file"]).is_file() for row in rows)
    before = {path: path.stat().st_mtime_ns for path in images}
    assert main(["batch", str(jobs_file), "-o", str(out), *RUN]) == 0
    assert "0 done, 6 skipped, 0 failed" in capsys.readouterr().out
    assert {path: path.stat().st_mtime_ns for path in images} == before
    assert len((out / "metadata.jsonl").read_text().splitlines()) == 6


def test_dataset_loads_with_datasets(tiny_pipeline_dir, tmp_path):
    datasets = pytest.importorskip("datasets", reason="datasets is in the test extra: pip install -e '.[test]'")
    out = tmp_path / "out"
    assert main(["batch", str(sweep(tmp_path, tiny_pipeline_dir, seeds=[3])), "-o", str(out), *RUN]) == 0
    data = datasets.load_dataset("imagefolder", data_dir=str(out), split="train")
    assert len(data) == 3 and set(data["seed"]) == {3} and data[0]["image"].size == (64, 64)
    assert "prompt" in data.column_names and "labels" in data.column_names


def test_changed_output_is_redone(tiny_pipeline_dir, tmp_path, capsys):
    jobs_file, out = sweep(tmp_path, tiny_pipeline_dir, cameras=["front"], seeds=[0]), tmp_path / "out"
    assert main(["batch", str(jobs_file), "-o", str(out), *RUN]) == 0
    (image,) = (out / "images").glob("*.png")
    Image.new("RGB", (64, 64)).save(image)  # re-saved without our metadata: no longer the job's output
    capsys.readouterr()
    assert main(["batch", str(jobs_file), "-o", str(out), *RUN]) == 0
    assert "1 done, 0 skipped" in capsys.readouterr().out


def test_killed_run_resumes(tiny_pipeline_dir, tmp_path, capsys):
    jobs_file, out = sweep(tmp_path, tiny_pipeline_dir, steps=12), tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HF_HUB_OFFLINE": "1"}
    command = [sys.executable, "-m", "sq2img", "batch", str(jobs_file), "-o", str(out), *RUN]
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300  # a busy machine can take minutes to start the run
    while time.monotonic() < deadline and not list((out / ".jobs").glob("*.json")) and process.poll() is None:
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert process.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    finished = len(list((out / ".jobs").glob("*.json")))
    assert 1 <= finished < 6
    assert main(["batch", str(jobs_file), "-o", str(out), *RUN]) == 0
    assert f"{6 - finished} done, {finished} skipped, 0 failed" in capsys.readouterr().out
    assert len(list((out / "images").glob("*.png"))) == 6 and not temporaries(out)
    assert len((out / "metadata.jsonl").read_text().splitlines()) == 6


def test_failing_job_is_recorded_and_the_others_finish(tiny_pipeline_dir, tmp_path, capsys):
    model, controlnet = str(tiny_pipeline_dir / "model"), str(tiny_pipeline_dir / "controlnet")
    base = {"scene": str(SCENE), "camera": "front", "prompt": "a room", "size": "64x64", "steps": 2, "model": model}
    lines = [
        {**base, "seed": 1, "controlnets": {"depth": controlnet}},
        {**base, "seed": 2, "controlnets": {"depth": "nobody/no-such-controlnet"}},  # not in the cache: offline
        {**base, "seed": 3, "controlnets": {"depth": controlnet}},
    ]
    jobs_file, out = tmp_path / "jobs.jsonl", tmp_path / "out"
    jobs_file.write_text("".join(json.dumps(line) + "\n" for line in lines))
    assert main(["batch", str(jobs_file), "-o", str(out), *RUN, "--offline"]) == 1
    assert "2 done, 0 skipped, 1 failed" in capsys.readouterr().out
    (failure,) = [json.loads(line) for line in (out / "failed.jsonl").read_text().splitlines()]
    assert failure["line"] == 2 and failure["job"]["seed"] == 2 and "no-such-controlnet" in failure["error"]
    assert sorted(path.name.rsplit("_", 1)[1] for path in (out / "images").glob("*.png")) == ["seed1.png", "seed3.png"]


def test_whole_file_checked_first(tiny_pipeline_dir, tmp_path, capsys):
    good = {"scene": str(SCENE), "camera": "front", "prompt": "a room", "size": "64x64"}
    jobs_file, out = tmp_path / "jobs.jsonl", tmp_path / "out"
    jobs_file.write_text(
        "\n".join(
            [
                json.dumps(good),
                "{not json",
                json.dumps({**good, "camera": "frnt"}),
                json.dumps({**good, "scene": "missing.sq.json"}),
                json.dumps({**good, "stpes": 3}),
            ]
        )
        + "\n"
    )
    assert main(["batch", str(jobs_file), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    for number, words in ((2, "not JSON"), (3, "front"), (4, "no such file"), (5, "stpes")):
        assert any(f"jobs.jsonl:{number}:" in line and words in line for line in err.splitlines()), (number, err)
    assert ":1:" not in err and not out.exists()


def test_toml_sweep_problems_name_the_key(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(f'scenes = ["{SCENE}"]\ncameras = ["orbit x"]\n')
    with pytest.raises(Exception, match="orbit N"):
        read_jobs(path)
    path.write_text("scenes = [\n")
    with pytest.raises(Exception, match="not TOML"):
        read_jobs(path)


@pytest.fixture(scope="module")
def ray_cluster():
    """One local 2-CPU Ray for the module's Ray tests (starting one costs seconds on a busy machine)."""
    ray = pytest.importorskip("ray", reason="Ray is optional: pip install -e '.[ray]' to test the ray engine")
    env = {"HF_HUB_OFFLINE": "1", "PYTHONPATH": str(ROOT)}
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, runtime_env={"env_vars": env})
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


def test_ray_on_an_existing_cluster_gives_the_local_pixels(ray_cluster, tiny_pipeline_dir, tmp_path, capsys):
    """A second driver (the CLI in its own process) joins the running Ray with --ray-address; 2 chunks of 2."""
    jobs_file = sweep(tmp_path, tiny_pipeline_dir, cameras=["front"], seeds=[0, 1, 2, 3])
    batched = ["--batch-size", "2"]
    assert main(["batch", str(jobs_file), "-o", str(tmp_path / "local"), *RUN, *batched]) == 0
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HF_HUB_OFFLINE": "1"}
    ray_run = ["--engine", "ray", "--workers", "2", "--ray-address", ray_cluster, *batched]
    command = [sys.executable, "-m", "sq2img", "batch", str(jobs_file), "-o", str(tmp_path / "ray"), *RUN, *ray_run]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and "4 done, 0 skipped, 0 failed" in done.stdout, done.stderr[-2000:]
    joined = [line for line in done.stderr.splitlines() if "joining the Ray cluster" in line]
    assert len(joined) == 1 and "that cluster's own security" in joined[0]  # issue 29, case 2
    local = sorted((tmp_path / "local" / "images").glob("*.png"))
    assert len(local) == 4
    for path in local:  # the same kernels: same machine, threads and calls of 2, so bit for bit
        assert np.array_equal(pixels(path), pixels(tmp_path / "ray" / "images" / path.name))


def test_ray_pool_the_cluster_cannot_place_is_refused(ray_cluster, tmp_path):
    from sq2img.engines import EngineSettings, get_engine

    with pytest.raises(Exception, match="need 1 GPUs .* the Ray cluster has 0"):
        get_engine("ray", tmp_path, EngineSettings(workers=1, gpus_per_worker=1))
    with pytest.raises(Exception, match="3 workers need 3 CPUs"):
        get_engine("ray", tmp_path, EngineSettings(workers=3))


def test_ray_missing_says_how_to_install(tiny_pipeline_dir, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    jobs_file = sweep(tmp_path, tiny_pipeline_dir, cameras=["front"], seeds=[0])
    assert main(["batch", str(jobs_file), "-o", str(tmp_path / "out"), *RUN, "--engine", "ray"]) == 2
    assert "pip install 'sq2img[ray]'" in capsys.readouterr().err


def test_written_jobs_read_back_as_the_same_jobs(tiny_pipeline_dir, tmp_path, capsys):
    jobs_file, written = sweep(tmp_path, tiny_pipeline_dir), tmp_path / "jobs.jsonl"
    assert main(["batch", str(jobs_file), "-o", str(tmp_path / "out"), "--dry-run", "--write-jobs", str(written)]) == 0
    assert [job.hash for _, job in read_jobs(written)] == [job.hash for _, job in read_jobs(jobs_file)]
    assert [line for line, _ in read_jobs(written)] == [1, 2, 3, 4, 5, 6]
    lines = written.read_text().splitlines()
    changed = json.loads(lines[0])
    changed["scene_sha256"] = "0" * 64  # the scene changed since planning: refused up front
    written.write_text(json.dumps(changed) + "\n")
    with pytest.raises(Exception, match="changed since the job was planned"):
        read_jobs(written)


def test_ray_worker_that_dies_fails_its_job_only(ray_cluster, tiny_pipeline_dir, tmp_path):
    import ray

    from sq2img.engines import EngineSettings, get_engine

    jobs = [job for _, job in read_jobs(sweep(tmp_path, tiny_pipeline_dir, cameras=["front"], seeds=[0, 1, 2]))]
    engine = get_engine("ray", tmp_path / "out", EngineSettings(gl="raycast", threads=1, workers=1))
    try:
        ray.kill(engine._actors[-1])  # the first job goes to it: as if the machine ran out of memory; replaced
        outcomes = list(engine.run(jobs))
    finally:
        engine.close()
    errors = [outcome.error for outcome in outcomes if outcome.error]
    assert len(outcomes) == 3 and len(errors) == 1 and "the worker died" in errors[0]
    assert len(list((tmp_path / "out" / "images").glob("*.png"))) == 2


def test_batch_size_draws_several_images_per_call(tiny_pipeline_dir, tmp_path, capsys):
    """6 jobs in 2 diffusers calls of 3: each image from its own seed, one at a time's within the batch tolerance."""
    from sq2img.metadata import read_metadata

    jobs_file = sweep(tmp_path, tiny_pipeline_dir)
    assert main(["batch", str(jobs_file), "-o", str(tmp_path / "one"), *RUN]) == 0
    assert main(["batch", str(jobs_file), "-o", str(tmp_path / "three"), *RUN, "--batch-size", "3"]) == 0
    assert "6 done, 0 skipped, 0 failed" in capsys.readouterr().out
    singles = sorted((tmp_path / "one" / "images").glob("*.png"))
    assert len(singles) == 6
    batches = []
    for path in singles:
        assert_batch_close(pixels(tmp_path / "three" / "images" / path.name), pixels(path))  # other kernels
        assert "batch" not in read_metadata(path)
        batches.append(read_metadata(tmp_path / "three" / "images" / path.name)["batch"])
    assert sorted(batch["index"] for batch in batches) == [0, 0, 1, 1, 2, 2] and {b["images"] for b in batches} == {3}
    assert len({pixels(path).tobytes() for path in singles}) == 6  # 3 views x 2 seeds: all different


def test_engine_settings_are_checked(tiny_pipeline_dir, tmp_path, capsys):
    jobs_file = sweep(tmp_path, tiny_pipeline_dir, cameras=["front"], seeds=[0])
    for flags, words in (
        (["--batch-size", "0"], "--batch-size must be a whole number of at least 1"),
        (["--ray-address", "auto"], "--ray-address is a setting of the ray engine"),
        (["--gpus-per-worker", "1"], "--gpus-per-worker is a setting of the ray engine"),
        (["--workers", "2"], "the local engine is one worker"),
    ):
        assert main(["batch", str(jobs_file), "-o", str(tmp_path / "out"), *RUN, *flags]) == 2
        assert words in capsys.readouterr().err
    assert not (tmp_path / "out" / "images").exists()


def test_two_controlnets_batch_like_one(tiny_pipeline_dir):
    """Several ControlNet units in one batched call: each image its own call's within the batch tolerance."""
    from sq2img.generation import load_generator

    units = {"depth": tiny_pipeline_dir / "controlnet", "seg": tiny_pipeline_dir / "controlnet_seg"}
    generator = load_generator(tiny_pipeline_dir / "model", units, device="cpu", progress=False)
    rng = np.random.default_rng(0)
    controls = [{name: rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for name in units} for _ in range(3)]
    options = {"steps": 2, "controlnet_scale": {"depth": 1.0, "seg": 0.6}}
    calls = [
        call
        for i, c in enumerate(controls)
        for call in generator.image_calls(c, *generator.request("a room", seed=i, **options))
    ]
    batched = generator.draw_calls(calls, batch_size=3)
    for i, image in enumerate(batched):
        (alone,) = generator.generate(controls[i], "a room", seed=i, **options)
        assert_batch_close(pixels_of(image), pixels_of(alone))
        assert json.loads(image.info["sq2img"])["batch"] == {"images": 3, "index": i}
    assert not np.array_equal(pixels_of(batched[0]), pixels_of(batched[1]))


def pixels_of(image):
    return np.asarray(image.convert("RGB")).astype(int)


def test_sweep_controlnets_go_to_the_condition_sets_that_have_them(tiny_pipeline_dir, tmp_path):
    depth, seg = tiny_pipeline_dir / "controlnet", tiny_pipeline_dir / "controlnet_seg"
    path = tmp_path / "sweep.toml"
    lines = [
        f'scenes = ["{SCENE}"]',
        'cameras = ["front"]',
        "conditions = [{ depth = 1.0 }, { depth = 0.8, seg = 0.5 }]",
        f'controlnets = {{ depth = "{depth}", seg = "{seg}" }}',
    ]
    path.write_text("\n".join(lines) + "\n")
    jobs = [job for _, job in read_jobs(path)]
    assert [job.controlnets for job in jobs] == [{"depth": str(depth)}, {"depth": str(depth), "seg": str(seg)}]
    path.write_text("\n".join([*lines[:3], f'controlnets = {{ depth = "{depth}", normal = "{seg}" }}']) + "\n")
    with pytest.raises(Exception, match="`controlnets` names 'normal', which no set of `conditions` has"):
        read_jobs(path)


# -- carry: views of one scene that agree ----------------------------------------------------------
def test_carry_groups_the_views_of_one_scene_prompt_style_and_seed(tiny_pipeline_dir, tmp_path):
    from sq2img.engines import chunks

    plain = [job for _, job in read_jobs(sweep(tmp_path, tiny_pipeline_dir))]
    jobs = [job for _, job in read_jobs(sweep(tmp_path, tiny_pipeline_dir, carry=True, carry_strength=0.5))]
    assert [job.camera for job in jobs] == [job.camera for job in plain]
    for seed in (0, 1):
        front, first, second = [job for job in jobs if job.seed == seed]
        assert front.hash == next(p.hash for p in plain if p.seed == seed)  # a group's first job: as without carry
        assert front.carry_from == [] and front.carry_strength == 0
        assert first.carry_from == [front.hash] and second.carry_from == [front.hash, first.hash]
        assert second.carry_strength == 0.5
    assert [len(chunk) for chunk in chunks(jobs, 1)] == [3, 3]  # a group is one chunk: one worker, in order
    assert [len(chunk) for chunk in chunks(plain, 1)] == [1] * 6
    written = tmp_path / "jobs.jsonl"
    written.write_text("".join(json.dumps(job.to_dict()) + "\n" for job in jobs))
    assert [job.hash for _, job in read_jobs(written)] == [job.hash for job in jobs]
    written.write_text("".join(json.dumps(job.to_dict()) + "\n" for job in jobs[1:]))  # the group's first is gone
    with pytest.raises(Exception, match=r"jobs.jsonl:1: `carry_from` names job \w{12}, which is not a job before it"):
        read_jobs(written)
    with pytest.raises(Exception, match="sweep.toml: carry_strength must be a finite number from 0 to 1"):
        read_jobs(sweep(tmp_path, tiny_pipeline_dir, carry=True, carry_strength=1.5))
    with pytest.raises(Exception, match="`carry_strength` is the strength of `carry`"):
        read_jobs(sweep(tmp_path, tiny_pipeline_dir, carry_strength=0.5))


def test_batch_carry_draws_each_view_over_the_earlier_ones_and_resumes(
    tiny_pipeline_dir, tiny_pipeline_args, tmp_path, capsys
):
    from sq2img.edit.carry import carry
    from sq2img.metadata import read_metadata
    from sq2img.render import Renderer
    from sq2img.views import load_job_scene

    jobs_file, out = sweep(tmp_path, tiny_pipeline_dir, seeds=[0], carry=True), tmp_path / "out"
    assert main(["batch", str(jobs_file), "-o", str(out), "--dry-run"]) == 0
    assert "3 jobs, 3 images, 2 of them carrying from earlier views (carry)" in capsys.readouterr().out
    assert main(["batch", str(jobs_file), "-o", str(out), *RUN]) == 0
    assert "3 done, 0 skipped, 0 failed" in capsys.readouterr().out
    front, first, second = [job for _, job in read_jobs(jobs_file)]
    images = {job.camera: out / "images" / job.image_names()[0] for job in (front, first, second)}
    record = read_metadata(images["orbit_01"])["carry"]
    assert record["sources"][0][0] in {images["front"].name, images["orbit_00"].name}
    assert "carry" not in read_metadata(images["front"])
    layer_file = out / "images" / record["layers"][0]
    with Image.open(layer_file) as opened:
        layer = np.asarray(opened.convert("RGBA"))
    kept = layer[..., 3] > 0
    assert kept.mean() > 0.05 and np.array_equal(pixels(images["orbit_01"])[kept], layer[kept][:, :3])
    with Renderer("raycast") as renderer:  # what the first view carries: its render and the front image's
        scene = load_job_scene(front)
        source, target = (renderer.render(scene, job.camera_object(), preview=False) for job in (front, first))
    expected = carry(pixels(images["front"]), source, scene, target, scene)
    first_layer = out / "images" / read_metadata(images["orbit_00"])["carry"]["layers"][0]
    with Image.open(first_layer) as opened:
        assert np.array_equal(np.asarray(opened)[..., 3] > 0, expected.mask)
    rows = {row["camera"]: row for row in map(json.loads, (out / "metadata.jsonl").read_text().splitlines())}
    assert (
        rows["orbit_00"]["carried_from"] == [f"images/{images['front'].name}"] and "carried_from" not in rows["front"]
    )
    assert rows["orbit_01"]["carried_file"] == f"images/{layer_file.name}"
    before = {camera: pixels(path) for camera, path in images.items()}
    images["orbit_01"].unlink()  # redone over its sources read back from the folder: the same pixels
    assert main(["batch", str(jobs_file), "-o", str(out), *RUN]) == 0
    assert "1 done, 2 skipped, 0 failed" in capsys.readouterr().out
    assert np.array_equal(pixels(images["orbit_01"]), before["orbit_01"])
    again = tmp_path / "again"
    assert (
        main(["reproduce", str(images["orbit_01"]), "--scene", str(SCENE), "-o", str(again), "-q", *tiny_pipeline_args])
        == 0
    )
    assert "(identical pixels; carried: " in capsys.readouterr().out
    datasets = pytest.importorskip("datasets", reason="datasets is in the test extra: pip install -e '.[test]'")
    data = datasets.load_dataset("imagefolder", data_dir=str(out), split="train")  # rows with and without carry
    assert len(data) == 3 and [value is None for value in data["carried_fraction"]].count(True) == 1  # the front


def test_ray_runs_a_carry_group_on_one_worker_with_the_local_pixels(ray_cluster, tiny_pipeline_dir, tmp_path):
    from sq2img.engines import EngineSettings, get_engine

    jobs = [job for _, job in read_jobs(sweep(tmp_path, tiny_pipeline_dir, seeds=[0, 1], carry=True))]
    for engine_name, workers in (("ray", 2), ("local", None)):
        settings = EngineSettings(gl="raycast", threads=1, workers=workers)
        engine = get_engine(engine_name, tmp_path / engine_name, settings)
        try:
            outcomes = list(engine.run(jobs))
        finally:
            engine.close()
        assert [outcome.error for outcome in outcomes] == [None] * 6
    for job in jobs:  # two groups on two workers, each drawn in order: the local pixels
        name = job.image_names()[0]
        assert np.array_equal(pixels(tmp_path / "ray" / "images" / name), pixels(tmp_path / "local" / "images" / name))
