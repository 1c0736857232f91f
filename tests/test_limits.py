"""sq2img.limits and sq2img.text: the one set of bounds, and terminal-safe text."""

import pytest

from sq2img import limits
from sq2img.errors import Sq2imgError
from sq2img.text import terminal_safe


@pytest.mark.parametrize(
    "value", [0, 1001, 1.5, float("nan"), float("inf"), "30", True, None, pytest.param(10**5000, id="huge"), [3]]
)
def test_integers_outside_the_range_or_not_whole_are_refused_by_name(value):
    with pytest.raises(Sq2imgError, match="^steps must be a whole number from 1 to 1000, got "):
        limits.check_integer(value, "steps", 1, limits.MAX_STEPS)


def test_integral_floats_are_accepted_and_flags_can_rename_parameters():
    assert limits.check_integer(30.0, "steps", 1, 1000) == 30
    with pytest.raises(Sq2imgError, match="^--steps must"):
        limits.check_integer(0, "steps", 1, 1000, names={"steps": "--steps"})


def test_huge_numbers_are_described_not_printed():
    with pytest.raises(Sq2imgError) as caught:
        limits.check_number(10**5000, "guidance_scale", 0, 100)
    assert "a number of about 5000 digits" in str(caught.value) and len(str(caught.value)) < 120


def test_seeds_must_fit_for_every_image_of_a_call():
    assert limits.check_seed(2**32 - 1) == 2**32 - 1
    with pytest.raises(Sq2imgError, match="passes the largest seed"):
        limits.check_seed(2**32 - 2, count=3)
    with pytest.raises(Sq2imgError, match="from 0 to 4294967295"):
        limits.check_seed(-1)


def test_sizes_are_bounded_per_side_and_in_all():
    assert limits.check_size(8192, 2048) == (8192, 2048)
    with pytest.raises(Sq2imgError, match="more than the 16777216"):
        limits.check_size(8192, 8192)
    with pytest.raises(Sq2imgError, match="width must be a whole number from 1 to 8192"):
        limits.check_size(65536, 8)


def test_generation_options_come_back_checked():
    from sq2img.generation.options import ControlUnit, SamplingOptions

    sampling = SamplingOptions(steps=30, guidance_scale=7, num_images=2, seed=5)
    assert (sampling.steps, sampling.guidance_scale, sampling.num_images, sampling.seed) == (30, 7.0, 2, 5)
    unit = ControlUnit("depth", None, 1, 0, 1)
    assert (unit.scale, unit.start, unit.end) == (1.0, 0.0, 1.0)
    with pytest.raises(Sq2imgError, match="control_start 0.5 and control_end 0.5"):
        ControlUnit("depth", None, 1, 0.5, 0.5)


def test_primitive_count():
    limits.check_primitive_count(limits.MAX_PRIMITIVES)
    with pytest.raises(Sq2imgError, match="^a.sq.json: the scene has 20001 primitives"):
        limits.check_primitive_count(20001, "a.sq.json")


def test_control_and_bidirectional_characters_are_escaped():
    assert terminal_safe("\x1b[31mred\x1b[0m") == "\\x1b[31mred\\x1b[0m"
    assert terminal_safe("a\nb\tc\x07\x9b") == "a\\x0ab\\x09c\\x07\\x9b"
    assert terminal_safe("evil\u202egnp.exe") == "evil\\u202egnp.exe"
    assert terminal_safe("plain ümlaut 漢字 ✓") == "plain ümlaut 漢字 ✓"
    assert terminal_safe(42) == "42"
