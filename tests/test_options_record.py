"""The option values (ModelSpec, ControlUnit, SamplingOptions) and the versioned image record."""

import dataclasses
import json
from pathlib import Path

import pytest

from sq2img.errors import Sq2imgError
from sq2img.generation.lora import Lora
from sq2img.generation.options import ControlUnit, ModelSpec, SamplingOptions, parameter_names, units_for
from sq2img.record import RECORD_VERSION, ImageRecord

RECORD_V0 = Path(__file__).parent / "data" / "record_v0.json"
"""The record of an image drawn by sq2img before records had a version (render of examples/corner, tiny model)."""


# -- option values -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: SamplingOptions(steps=0), "steps must be a whole number from 1 to 1000, got 0"),
        (lambda: SamplingOptions(guidance_scale=float("nan")), "guidance_scale must be a finite number"),
        (lambda: SamplingOptions(num_images=65), "num_images must be a whole number from 1 to 64"),
        (lambda: SamplingOptions(seed=2**32 - 1, num_images=2), r"seed 4294967295 \+ 2 images passes the largest"),
        (lambda: SamplingOptions(sampler="euler b"), "`sampler` 'euler b' is not one sq2img knows"),
        (lambda: SamplingOptions(width=100, height=64), "image size 100x64 must be positive multiples of 8"),
        (lambda: SamplingOptions(width=64), "`width` and `height` go together"),
        (lambda: SamplingOptions(strength=0.5), "`strength` needs an `init_image`"),
        (lambda: SamplingOptions(steps=2, init_image="x.png", strength=0.1), "`strength` 0.1 of 2 steps leaves no"),
        (lambda: ControlUnit("seg", scale=11), r"controlnet_scale\['seg'\] must be a number from 0 to 10"),
        (lambda: ControlUnit(start=0.5, end=0.5), "control_start 0.5 and control_end 0.5 must satisfy"),
        (lambda: ModelSpec(device="tpu"), "unknown device 'tpu'"),
        (lambda: ModelSpec(dtype="fp8"), "unknown dtype 'fp8'"),
        (lambda: ModelSpec(loras=["a.safetensors:99"]), r"loras\[0\].weight must be"),
        (lambda: ModelSpec(controlnets={}), "`controlnets` is empty"),
    ],
)
def test_each_value_checks_itself_once_naming_the_parameter(build, message):
    with pytest.raises(Sq2imgError, match=message):
        build()


def test_the_cli_and_the_record_name_parameters_their_own_way():
    with parameter_names({"steps": "--steps"}), pytest.raises(Sq2imgError, match="^--steps must be a whole"):
        SamplingOptions(steps=0)
    with pytest.raises(Sq2imgError, match="^steps must be"):  # outside the block: the parameter again
        SamplingOptions(steps=0)
    with parameter_names({"strength": "options.strength"}), pytest.raises(Sq2imgError, match="^options.strength"):
        SamplingOptions(init_image="x.png", strength=2)


def test_values_are_frozen_and_normalised():
    sampling = SamplingOptions(prompt="a room", steps=20.0, sampler="DPM++ 2M Karras", init_image="x.png")
    assert (sampling.steps, sampling.sampler, sampling.strength) == (20, "dpm++ 2m karras", 0.75)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sampling.steps = 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        ControlUnit().scale = 2.0
    spec = ModelSpec("model", "controlnet", loras=["detail.safetensors:0.5"])
    assert spec.controlnets == {"depth": "controlnet"} and spec.loras == (Lora("detail.safetensors", 0.5),)
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.device = "cpu"
    assert sampling.replace(steps=3).steps == 3 and sampling.steps == 20


def test_units_from_one_scale_a_list_or_a_dict():
    assert [u.scale for u in units_for(("depth", "seg"), 0.5)] == [0.5, 0.5]
    assert [u.scale for u in units_for(("depth", "seg"), [1, 0.6])] == [1.0, 0.6]
    assert [u.condition for u in units_for(("depth", "seg"), {"seg": 0.6, "depth": 1})] == ["depth", "seg"]
    with pytest.raises(Sq2imgError, match="`controlnet_scale` has nothing for 'seg'"):
        units_for(("depth", "seg"), {"depth": 1.0})


def test_values_round_trip_through_their_record_json():
    sampling = SamplingOptions("a room", "blurry", "japandi", 12, 5.0, "euler a", 7, 64, 96, 3)
    options = json.loads(json.dumps(sampling.to_record()))
    assert options["sampler"] == "Euler a" and options["base_seed"] == 7
    assert SamplingOptions.from_record(options) == sampling
    img2img = sampling.replace(init_image="photo.png", strength=0.5)
    assert SamplingOptions.from_record(img2img.to_record(), init_image="photo.png") == img2img
    with pytest.raises(Sq2imgError, match="made from an init image"):
        SamplingOptions.from_record(img2img.to_record())
    unit = ControlUnit("seg", "some/controlnet", 0.6, 0.1, 0.9)
    assert ControlUnit.from_record(json.loads(json.dumps(unit.to_record()))) == unit
    spec = ModelSpec("model", {"depth": None, "seg": "seg-net"}, "cpu", "fp32", loras=["a/b:0.7"], model_config="cfg")
    assert ModelSpec.from_record(json.loads(json.dumps(spec.to_record()))) == spec
    with pytest.raises(Sq2imgError, match="unknown key 'modle'"):
        ModelSpec.from_record({"modle": "x"})


# -- the image record ----------------------------------------------------------------------------
def _old_record():
    return json.loads(RECORD_V0.read_text())


def test_a_record_written_before_versions_reads_as_version_0():
    record = ImageRecord.read(_old_record(), "old.png")
    assert record.record_version == 0
    assert record.units() == (ControlUnit("depth", "controlnet", 1.0, 0.0, 1.0),)
    sampling = record.sampling()
    assert (sampling.seed, sampling.steps, sampling.width, sampling.height, sampling.num_images) == (3, 2, 64, 64, 1)
    assert sampling.prompt == record.prompt  # the styled prompt: a changed preset cannot change the pixels
    assert record.control_images == {"depth": "corner_front_control.png"}
    written = record.to_json()
    assert written["record_version"] == RECORD_VERSION
    assert {k: v for k, v in written.items() if k != "record_version"} == _old_record()  # nothing else changes
    again = ImageRecord.read(json.loads(json.dumps(written)), "new.png")
    assert again.record_version == RECORD_VERSION and again.to_json() == written


def test_a_record_from_before_several_controlnets_gets_its_one_depth_unit():
    old = _old_record()
    (unit,) = old.pop("controlnets")
    old["model"]["controlnet"] = unit["model"]
    old["control_sha256"], old["control_image"] = unit["control_sha256"], old.pop("control_images")["depth"]
    old["options"].update(controlnet_scale=0.8, control_start=0.0, control_end=0.5)
    record = ImageRecord.read(old, "older.png")
    assert record.units() == (ControlUnit("depth", "controlnet", 0.8, 0.0, 0.5),)
    assert record.controlnets[0]["control_sha256"] == unit["control_sha256"]
    assert record.control_images == {"depth": old["control_image"]}
    old["options"]["controlnet_scale"] = 50
    with pytest.raises(Sq2imgError, match="older.png: sq2img metadata options.controlnet_scale must be a number"):
        ImageRecord.read(old, "older.png")


def test_a_record_of_a_newer_format_or_altered_units_is_refused():
    record = _old_record()
    with pytest.raises(Sq2imgError, match="record_version 2 is not one this sq2img reads"):
        ImageRecord.read({**record, "record_version": RECORD_VERSION + 1}, "x.png")
    record["controlnets"][0]["scale"] = -1
    with pytest.raises(Sq2imgError, match=r"x.png: sq2img metadata controlnets\[0\].scale must be .*altered"):
        ImageRecord.read(record, "x.png")


def test_generated_images_carry_the_record_version(tiny_pipeline_dir):
    import numpy as np

    from sq2img.generation import load_generator

    generator = load_generator(tiny_pipeline_dir / "model", tiny_pipeline_dir / "controlnet", "cpu", progress=False)
    control = np.zeros((64, 64, 3), dtype=np.uint8)
    request = SamplingOptions("a room", steps=1, seed=4)
    (image,) = generator.generate(control, request, units=(ControlUnit(scale=0.5),))
    record = ImageRecord.read(json.loads(image.info["sq2img"]), "new.png")
    assert record.record_version == RECORD_VERSION
    assert record.units()[0].scale == 0.5 and record.sampling().seed == 4
    (same,) = generator.generate(control, "a room", steps=1, seed=4, controlnet_scale=0.5)  # the shorthand
    assert np.array_equal(np.asarray(image), np.asarray(same))
