"""What A1111 users expect of `render`: samplers, long and weighted prompts, random seeds, no silent
overwrite, a quiet console. Through the real CLI on the tiny offline pipeline."""

import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from sq2img.cli import main
from sq2img.errors import Sq2imgError, Sq2imgWarning
from sq2img.generation import load_generator
from sq2img.generation.prompts import parse_weights, prompt_embeddings
from sq2img.generation.regional import RegionalPrompts
from sq2img.generation.samplers import SAMPLERS, sampler_key
from sq2img.metadata import read_metadata
from sq2img.scene import load_scene, save_scene

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "examples" / "living_room.sq.json"
TINY = ["--gl", "raycast", "--size", "64x64", "--steps", "2", "--quiet", "--camera", "front"]
LONG = "a cosy living room with a green velvet sofa, " * 4  # the tiny tokenizer: one token per character
pytestmark = pytest.mark.usefixtures("single_torch_thread")


@pytest.fixture
def render(tiny_pipeline_args, tmp_path):
    def run(*extra, out="out", scene=SCENE):
        folder = tmp_path / out
        return main(["render", str(scene), "-o", str(folder), *TINY, *tiny_pipeline_args, *extra]), folder

    return run


@pytest.fixture(scope="module")
def generator(tiny_pipeline_dir):
    return load_generator(tiny_pipeline_dir / "model", tiny_pipeline_dir / "controlnet", device="cpu", progress=False)


def pixels(path):
    with Image.open(path) as image:
        return np.asarray(image.convert("RGB"))


# -- prompts: A1111 weights, any length ------------------------------------------------------------
def test_weight_syntax_is_parsed_as_a1111_does():
    assert parse_weights("a (cosy:1.3) room, [dark] \\(x\\)") == [
        ("a ", 1.0),
        ("cosy", 1.3),
        (" room, ", 1.0),
        ("dark", pytest.approx(1 / 1.1)),
        (" (x)", 1.0),
    ]
    assert parse_weights("((very)) plain") == [("very", pytest.approx(1.21)), (" plain", 1.0)]
    assert parse_weights("one BREAK two") == [("one", 1.0), ("BREAK", -1.0), ("two", 1.0)]
    assert parse_weights("unclosed (warm") == [("unclosed ", 1.0), ("warm", pytest.approx(1.1))]
    assert parse_weights("") == [("", 1.0)]
    assert parse_weights("BREAK") == [("BREAK", -1.0)]
    with pytest.raises(Sq2imgError, match="prompt weight '500' .* from 0 to 100"):
        parse_weights("(word:500)")


def test_short_prompts_get_exactly_the_pipelines_own_embeddings(generator):
    pipeline = generator.pipeline
    ours, tokens = prompt_embeddings(pipeline, "sd", ["a living room"], "blurry")
    theirs = pipeline.encode_prompt("a living room", "cpu", 1, True, "blurry")
    assert prompt_embeddings(pipeline, "sd", ["BREAK"], "")[1] == 77  # nothing to encode: one empty chunk
    assert tokens == 77
    assert torch.equal(ours["prompt_embeds"], theirs[0]) and torch.equal(ours["negative_prompt_embeds"], theirs[1])


def test_long_prompts_are_chunked_not_cut_and_weights_change_embeddings(generator):
    pipeline = generator.pipeline
    assert len(pipeline.tokenizer(LONG, add_special_tokens=False, verbose=False).input_ids) > 120
    long, tokens = prompt_embeddings(pipeline, "sd", [LONG], "")
    cut = pipeline.encode_prompt(LONG, "cpu", 1, True)[0]  # diffusers' own: the first 77 tokens
    assert tokens == 2 * 77 and long["prompt_embeds"].shape == (1, 154, 32)
    assert long["negative_prompt_embeds"].shape == (1, 154, 32)  # padded to the prompt's length
    assert not torch.equal(long["prompt_embeds"][:, :77], cut)  # a 75-token chunk, its own EOS
    empty = prompt_embeddings(pipeline, "sd", [""], "")[0]["prompt_embeds"]
    assert not torch.allclose(long["prompt_embeds"][:, 77:], empty)  # the words after token 75 are there
    with pytest.raises(Sq2imgError, match="is 17 chunks of 75 tokens, more than the 16 sq2img encodes"):
        prompt_embeddings(pipeline, "sd", ["x" * 75 * 17], "")
    plain = prompt_embeddings(pipeline, "sd", ["a living room"], "")[0]["prompt_embeds"]
    weighted = prompt_embeddings(pipeline, "sd", ["a (living:1.5) room"], "")[0]["prompt_embeds"]
    assert not torch.equal(plain, weighted)


def test_long_prompts_with_per_object_prompts(generator):
    labels = np.zeros((64, 64), np.uint8)
    labels[:, :32] = 1
    regions = RegionalPrompts(labels, ("a (green:1.2) velvet sofa",), ("sofa",))
    control = np.full((64, 64, 3), 120, np.uint8)
    first = generator.generate(control, LONG, "dark", seed=1, steps=2, regions=regions)[0]
    again = generator.generate(control, LONG, "dark", seed=1, steps=2, regions=regions)[0]
    assert np.array_equal(np.asarray(first), np.asarray(again))


def test_sdxl_long_and_weighted_prompts(tmp_path):
    from conftest import build_tiny_sdxl_pipeline

    from sq2img.generation import Generator

    root = build_tiny_sdxl_pipeline(tmp_path)
    sdxl = Generator(root / "model", root / "controlnet", device="cpu", progress=False)
    ours, tokens = prompt_embeddings(sdxl.pipeline, "sdxl", ["a room"], "")
    theirs = sdxl.pipeline.encode_prompt("a room", device="cpu", do_classifier_free_guidance=True)
    assert all(
        torch.equal(ours[key], value)
        for key, value in zip(
            ["prompt_embeds", "negative_prompt_embeds", "pooled_prompt_embeds", "negative_pooled_prompt_embeds"],
            theirs,
            strict=True,
        )
    )
    long, tokens = prompt_embeddings(sdxl.pipeline, "sdxl", [LONG], "")
    assert tokens == 154 and long["pooled_prompt_embeds"].shape == (1, 32)
    control = np.full((64, 64, 3), 120, np.uint8)
    (image,) = sdxl.generate(control, "a (room:1.3), " + LONG, "dark", seed=1, steps=2)
    assert image.size == (64, 64)


def test_cli_long_styled_prompt_is_kept_recorded_and_reproduced(render, tiny_pipeline_args, tmp_path, capfd):
    status, out = render("--prompt", LONG + "(sofa:1.4)", "--style", "rustic", "--seed", "3")
    assert status == 0
    assert "truncated" not in capfd.readouterr().err
    image = out / "living_room_front_seed3.png"
    record = read_metadata(image)
    assert record["prompt"].startswith(LONG + "(sofa:1.4), ") and record["prompt"].endswith(load_style_words("rustic"))
    argv = ["reproduce", str(image), "-o", str(tmp_path / "again"), "--quiet", *tiny_pipeline_args]
    assert main(argv) == 0 and "identical pixels" in capfd.readouterr().out
    _, plain = render("--prompt", LONG + "sofa", "--style", "rustic", "--seed", "3", out="plain")
    assert not np.array_equal(pixels(image), pixels(plain / image.name))  # the weight mattered


def load_style_words(name):
    from sq2img.styles import get_style

    return get_style(name).template.split("{prompt}")[-1].strip()


# -- samplers -------------------------------------------------------------------------------------
def test_sampler_names_map_to_schedulers_from_the_pipelines_config(generator):
    from sq2img.generation.samplers import scheduler_for

    classes = {name: type(scheduler_for(name, generator.scheduler_config)).__name__ for name in SAMPLERS}
    assert classes["unipc"] == "UniPCMultistepScheduler" and classes["euler a"] == "EulerAncestralDiscreteScheduler"
    assert scheduler_for("DPM++ 2M Karras", generator.scheduler_config).config.use_karras_sigmas
    assert sampler_key("DPM++_2M") == "dpm++ 2m" and sampler_key(None) == "unipc"
    with pytest.raises(Sq2imgError, match="did you mean 'euler a'"):
        sampler_key("eular a")


def test_cli_scheduler_is_used_recorded_and_reproduced(render, tiny_pipeline_args, tmp_path, capsys):
    _, default = render("--seed", "4", out="default")
    assert read_metadata(default / "living_room_front_seed4.png")["options"]["sampler"] == "UniPC"
    status, out = render("--seed", "4", "--scheduler", "dpm++ 2m karras")
    assert status == 0
    image = out / "living_room_front_seed4.png"
    record = read_metadata(image)
    assert record["options"]["sampler"] == "DPM++ 2M Karras"
    assert record["model"]["scheduler"] == "DPMSolverMultistepScheduler"
    assert "Sampler: DPM++ 2M Karras," in Image.open(image).info["parameters"]
    assert not np.array_equal(pixels(image), pixels(default / image.name))
    argv = ["reproduce", str(image), "-o", str(tmp_path / "again"), "--quiet", *tiny_pipeline_args]
    assert main(argv) == 0 and "identical pixels" in capsys.readouterr().out


def test_unknown_scheduler_is_one_line_before_anything_is_written(render, capsys):
    status, out = render("--scheduler", "dpm 2m")
    error = capsys.readouterr().err
    assert status == 2 and not out.exists()
    assert error.count("\n") == 1 and "--scheduler 'dpm 2m'" in error and "did you mean 'dpm++ 2m'?" in error


def test_batch_jobs_take_a_sampler_and_keep_their_names_without_one():
    from sq2img.views import Job, plan

    (job,) = plan(SCENE, cameras=["front"], prompts=["a"], size="64x64")
    assert Job.from_dict({**job.to_dict(), "sampler": "unipc"}).hash == job.hash
    assert Job.from_dict({**job.to_dict(), "sampler": "euler a"}).hash != job.hash
    with pytest.raises(Sq2imgError, match="`sampler` 'bogus'"):
        Job.from_dict({**job.to_dict(), "sampler": "bogus"})


# -- seeds ----------------------------------------------------------------------------------------
def test_seed_minus_one_draws_a_random_seed_printed_and_recorded(render, capsys):
    status, out = render("--seed", "-1", "--num-images", "2")
    assert status == 0
    printed = capsys.readouterr().out
    seed = int(printed.split("seed ", 1)[1].split()[0])
    assert f"--seed {seed}" in printed
    names = sorted(path.name for path in out.glob("*_seed*.png"))
    assert names == sorted(f"living_room_front_seed{seed + k}.png" for k in (0, 1))
    assert "seed-1" not in " ".join(names)
    assert read_metadata(out / names[0])["options"]["seed"] in (seed, seed + 1)


def test_no_seed_anywhere_is_random(render, tmp_path, capsys):
    save_scene(load_scene(SCENE).replace(seed=None), tmp_path / "free.sq.json")
    status, out = render(scene=tmp_path / "free.sq.json")
    assert status == 0 and "(random;" in capsys.readouterr().out
    (image,) = out.glob("free_front_seed*.png")
    assert image.name == f"free_front_seed{read_metadata(image)['options']['seed']}.png"


# -- no silent overwrite --------------------------------------------------------------------------
def test_a_second_render_into_the_folder_is_refused_unless_overwrite(render, capsys):
    _, out = render("--seed", "8")
    image = out / "living_room_front_seed8.png"
    before = image.read_bytes()
    status, _ = render("--seed", "8", "--prompt", "something else")
    error = capsys.readouterr().err
    assert status == 2 and image.read_bytes() == before
    assert f"{image}: written by an earlier run; pass --overwrite" in error and "-o" in error
    assert render("--seed", "9")[0] == 0  # other seeds: new names, nothing replaced
    assert render("--seed", "8", "--prompt", "something else", "--overwrite")[0] == 0
    assert read_metadata(image)["prompt"] == "something else"


def test_edit_and_reproduce_refuse_to_replace_images_too(render, tiny_pipeline_args, tmp_path, capsys):
    script = tmp_path / "edit.sqe"
    script.write_text("render first\nmove sofa by 0.2 0 0\nrender moved\n")
    save_scene(load_scene(SCENE).replace(seed=None), tmp_path / "free.sq.json")
    edit = ["edit", str(tmp_path / "free.sq.json"), str(script), "-o", str(tmp_path / "edit"), *TINY]
    edit += tiny_pipeline_args
    assert main(edit) == 0
    seed = int(capsys.readouterr().out.split("seed ", 1)[1].split()[0])  # no seed anywhere: a random one
    seeds = [read_metadata(tmp_path / "edit" / f"{name}.png")["options"]["seed"] for name in ("01_first", "02_moved")]
    assert seeds == [seed, seed]
    assert main(edit) == 2 and "01_first.png and 1 more: written by an earlier run" in capsys.readouterr().err
    assert main([*edit, "--overwrite"]) == 0
    _, out = render("--seed", "2")
    again = ["reproduce", str(out / "living_room_front_seed2.png"), "-o", str(tmp_path / "again"), "--quiet"]
    again += tiny_pipeline_args
    assert main(again) == 0
    assert main(again) == 2 and "pass --overwrite" in capsys.readouterr().err
    assert main([*again, "--overwrite"]) == 0


# -- console --------------------------------------------------------------------------------------
def test_library_noise_hides_third_party_warnings_only():
    from sq2img.cli.common import library_noise

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with library_noise():
            warnings.warn_explicit("deprecated", FutureWarning, "x.py", 1, module="transformers.utils")
            warnings.warn_explicit("fallback", UserWarning, "x.py", 1, module="torchvision.io")
            warnings.warn("unknown labels", Sq2imgWarning, stacklevel=1)
        with library_noise(debug=True):
            warnings.warn_explicit("deprecated", FutureWarning, "x.py", 1, module="transformers.utils")
    assert [str(w.message) for w in caught] == ["unknown labels", "deprecated"]


def test_the_inpainting_pipeline_keeps_the_dtype_and_says_nothing(tiny_pipeline_dir, capfd):
    from sq2img.generation import Generator

    bf16 = Generator(tiny_pipeline_dir / "model", tiny_pipeline_dir / "controlnet", "cpu", "bf16", progress=False)
    capfd.readouterr()
    assert bf16.inpainting_pipeline.unet.dtype == torch.bfloat16  # from_pipe used to cast all to float32
    assert bf16.pipeline.unet.dtype == bf16.pipeline.controlnet.dtype == torch.bfloat16
    assert "float32" not in capfd.readouterr().err


def test_quiet_render_prints_nothing_on_stderr_in_a_fresh_process(tiny_pipeline_args, tmp_path):
    argv = [sys.executable, "-m", "sq2img", "render", str(SCENE), "-o", str(tmp_path / "out"), *TINY]
    environment = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    environment.pop("TRANSFORMERS_VERBOSITY", None)
    run = subprocess.run(
        [*argv, *tiny_pipeline_args, "--prompt", LONG], capture_output=True, text=True, env=environment, timeout=300
    )
    assert run.returncode == 0, run.stderr
    assert run.stderr == ""
    assert run.stdout.splitlines()[-1].startswith("wrote ")


def test_an_altered_sampler_in_the_metadata_is_refused(render):
    from sq2img.record import ImageRecord

    _, out = render("--seed", "1", "--scheduler", "euler")
    record = read_metadata(out / "living_room_front_seed1.png")
    assert ImageRecord.read(record, "x.png").options["sampler"] == "Euler"
    record["options"]["sampler"] = "rm -rf"
    with pytest.raises(Sq2imgError, match="x.png: sq2img metadata `sampler` 'rm -rf' .*altered"):
        ImageRecord.read(record, "x.png")
