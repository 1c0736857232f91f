"""Torch devices and dtypes chosen by name, for generation and decomposition alike."""

from sq2img.errors import Sq2imgError

DEVICES = ("auto", "cuda", "mps", "cpu")
DTYPES = ("auto", "fp16", "bf16", "fp32")


def resolve_device(device="auto"):
    """The torch device name for ``device``: ``auto`` picks cuda, then mps, then cpu; ``cuda:N`` one GPU."""
    import torch

    kind, _, index = str(device).partition(":")
    if kind not in DEVICES or (index and not (kind == "cuda" and index.isdigit())):
        raise Sq2imgError(f"unknown device {device!r}; use one of {', '.join(DEVICES)} (or cuda:N)")
    if device == "auto":
        if torch.cuda.is_available():
            return "cuda"
        return "mps" if torch.backends.mps.is_available() else "cpu"
    if kind == "cuda" and not torch.cuda.is_available():
        raise Sq2imgError(f"--device {device}: no CUDA GPU is visible to torch; use --device cpu (or auto)")
    if index and int(index) >= torch.cuda.device_count():
        count = torch.cuda.device_count()
        raise Sq2imgError(f"--device {device}: torch sees {count} CUDA GPU(s); use cuda:0 to cuda:{count - 1}")
    if device == "mps" and not torch.backends.mps.is_available():
        raise Sq2imgError("--device mps: Apple MPS is not available; use --device cpu (or auto)")
    return device


def resolve_dtype(dtype, device):
    """``(name, torch.dtype)`` for ``dtype`` on ``device``: ``auto`` is fp16 on GPUs, fp32 on CPU."""
    import torch

    if dtype not in DTYPES:
        raise Sq2imgError(f"unknown dtype {dtype!r}; use one of {', '.join(DTYPES)}")
    if dtype == "auto":
        dtype = "fp32" if device == "cpu" else "fp16"
    if dtype == "fp16" and device == "cpu":
        raise Sq2imgError("--dtype fp16 is not supported on the CPU; use --dtype fp32 (or bf16)")
    return dtype, {"fp16": torch.float16, "bf16": torch.bfloat16, "fp32": torch.float32}[dtype]
