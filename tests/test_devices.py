"""Devices and dtypes by name, shared by generation and decomposition."""

import pytest
import torch

from sq2img import decompose, devices, generation
from sq2img.errors import Sq2imgError


@pytest.mark.parametrize("name", ["tpu", "cuda:x", "cpu:1", "", "gpu"])
def test_unknown_devices_name_the_choices(name):
    with pytest.raises(Sq2imgError, match="use one of auto, cuda, mps, cpu"):
        devices.resolve_device(name)


def test_generation_and_decomposition_share_one_resolver():
    assert generation.generator.resolve_placement is devices.resolve_placement
    assert decompose.resolve_device("cpu") == torch.device("cpu")
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert decompose.resolve_device("auto").type == expected
    assert decompose.resolve_device(None).type == expected
    with pytest.raises(Sq2imgError, match="tpu"):
        decompose.resolve_device("tpu")


def test_cuda_index_without_cuda_is_a_user_error(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(Sq2imgError, match="no CUDA GPU"):
        devices.resolve_device("cuda:0")


def test_dtype_by_name():
    assert devices.resolve_dtype("auto", "cpu") == ("fp32", torch.float32)
    assert devices.resolve_dtype("auto", "cuda") == ("fp16", torch.float16)
    with pytest.raises(Sq2imgError, match="fp16 is not supported on the CPU"):
        devices.resolve_dtype("fp16", "cpu")


def test_thread_count_from_argument_environment_or_load(monkeypatch):
    from sq2img.devices import THREADS_ENV, default_threads, resolve_threads

    monkeypatch.delenv(THREADS_ENV, raising=False)
    assert resolve_threads(3) == 3
    monkeypatch.setenv(THREADS_ENV, "2")
    assert resolve_threads() == 2 and resolve_threads(1) == 1
    for bad in ("0", "two", "1.5"):
        monkeypatch.setenv(THREADS_ENV, bad)
        with pytest.raises(Sq2imgError, match=THREADS_ENV):
            resolve_threads()
    with pytest.raises(Sq2imgError, match="threads=0"):
        resolve_threads(0)
    # Other processes' load takes CPUs away; at least one thread is always left.
    assert default_threads(cpus=2, load=0.0) == 2
    assert default_threads(cpus=2, load=1.1) == 1
    assert default_threads(cpus=2, load=6.0) == 1
    assert default_threads(cpus=16, load=1.0) == 15
