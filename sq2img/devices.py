"""Torch devices and dtypes chosen by name, for generation and decomposition alike."""

from typing import TYPE_CHECKING

from sq2img.errors import Sq2imgError

if TYPE_CHECKING:
    import torch

DEVICES = ("auto", "cuda", "mps", "cpu")
DTYPES = ("auto", "fp16", "bf16", "fp32")


def check_device_name(device: str) -> str:
    """``device`` if it is one sq2img knows by name (``auto``, ``cuda``, ``cuda:N``, ``mps``, ``cpu``)."""
    kind, _, index = str(device).partition(":")
    if kind not in DEVICES or (index and not (kind == "cuda" and index.isdigit())):
        raise Sq2imgError(f"unknown device {device!r}; use one of {', '.join(DEVICES)} (or cuda:N)")
    return device


def check_dtype_name(dtype: str) -> str:
    """``dtype`` if it is one of :data:`DTYPES`."""
    if dtype not in DTYPES:
        raise Sq2imgError(f"unknown dtype {dtype!r}; use one of {', '.join(DTYPES)}")
    return dtype


def resolve_device(device: str = "auto") -> str:
    """The torch device name for ``device``: ``auto`` picks cuda, then mps, then cpu; ``cuda:N`` one GPU."""
    import torch

    check_device_name(device)
    kind, _, index = str(device).partition(":")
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


def resolve_dtype(dtype: str, device: str) -> "tuple[str, torch.dtype]":
    """``(name, torch.dtype)`` for ``dtype`` on ``device``: ``auto`` is fp16 on GPUs, fp32 on CPU."""
    import torch

    check_dtype_name(dtype)
    if dtype == "auto":
        dtype = "fp32" if device == "cpu" else "fp16"
    if dtype == "fp16" and device == "cpu":
        raise Sq2imgError("--dtype fp16 is not supported on the CPU; use --dtype fp32 (or bf16)")
    return dtype, {"fp16": torch.float16, "bf16": torch.bfloat16, "fp32": torch.float32}[dtype]


def resolve_placement(
    device: str = "auto", dtype: str = "auto", cpu_offload: bool = False
) -> "tuple[str, str, torch.dtype]":
    """``(device, dtype name, torch.dtype)`` for a pipeline, refusing what this machine cannot do.

    Cheap (no model is touched), so commands call it before writing anything: a ``cuda`` device, an
    ``fp16`` dtype or ``cpu_offload`` on a machine without a GPU fail here, not after the control
    images are written.
    """
    device = resolve_device(device)
    name, torch_dtype = resolve_dtype(dtype, device)
    if cpu_offload and device == "cpu":
        raise Sq2imgError(
            "`cpu_offload` moves models to a GPU while they run; it needs `device` cuda (or auto on a GPU)"
        )
    return device, name, torch_dtype


THREADS_ENV = "SQ2IMG_THREADS"


def available_cpus() -> int:
    """CPUs this process may run on (its affinity mask, else the machine's count)."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _running_now(samples=3):
    """Runnable processes right now besides the caller (median of a few reads of /proc/loadavg), or None."""
    import statistics
    import time

    counts = []
    for _ in range(samples):
        try:
            with open("/proc/loadavg") as handle:
                counts.append(int(handle.read().split()[3].split("/")[0]) - 1)
        except (OSError, ValueError, IndexError):
            return None
        time.sleep(0.002)
    return statistics.median(counts)


def default_threads(cpus: int | None = None, load: float | None = None) -> int:
    """Torch CPU threads that hold up when other processes use the machine.

    torch's default (one thread per core) collapses on a shared machine: its threads meet at a
    barrier after every operation, so one thread descheduled by another process stalls them all
    (a 4x slow-down with one busy core of two). We take the CPUs the other processes leave free,
    at least one: their count is the larger of the 1-minute load average and the processes
    runnable right now (the average lags a load that just started). Too few threads on an idle
    machine costs at most the parallel speed-up; too many on a busy one costs far more.

    Parameters
    ----------
    cpus : int, optional
        Available CPUs (default :func:`available_cpus`).
    load : float, optional
        Busy CPUs besides this process (default: measured as above).

    Returns
    -------
    int
    """
    import os

    cpus = available_cpus() if cpus is None else cpus
    if load is None:
        try:
            load = os.getloadavg()[0]
        except (AttributeError, OSError):
            load = 0.0
        load = max(load, _running_now() or 0)
    return max(1, min(cpus, cpus - int(round(load))))


def resolve_threads(threads: int | str | None = None) -> int:
    """Torch CPU threads: ``threads`` if given, else ``$SQ2IMG_THREADS``, else :func:`default_threads`.

    Raises
    ------
    Sq2imgError
        When the count (or the environment variable) is not a whole number of at least 1.
    """
    import os

    source = "threads"
    if threads is None and os.environ.get(THREADS_ENV, "").strip():
        threads, source = os.environ[THREADS_ENV].strip(), f"${THREADS_ENV}"
    if threads is None:
        return default_threads()
    try:
        count = int(threads)
    except (TypeError, ValueError):
        count = 0
    if count < 1 or str(threads).strip() != str(count):
        raise Sq2imgError(f"{source}={threads!r}: give a whole number of CPU threads of at least 1")
    return count


def set_threads(threads: int | str | None = None) -> int:
    """Set torch's intra-op CPU threads (see :func:`resolve_threads`); returns the count set."""
    import torch

    count = resolve_threads(threads)
    torch.set_num_threads(count)
    return count
