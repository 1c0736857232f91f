"""Engines that run batch jobs: one seam, so adding an engine touches this module only.

An engine is a class registered in :data:`ENGINES` with ``__init__(out, settings)``,
``run(jobs) -> iterator of Outcome`` (in any order), ``warm_up(job)`` (load its pipeline in
every worker) and ``close()``. Each worker holds one :class:`Worker`: a renderer and the loaded
pipeline, kept across jobs; it runs jobs in chunks (:func:`chunks`) of up to ``batch_size``
images, drawn in one diffusers call; a carry group (views of one scene that agree) is one chunk, so
one worker (one actor) draws it in its order.

* ``local``: this process, jobs in order, the pipeline loaded once per model.
* ``ray``: a Ray actor pool (``pip install 'sq2img[ray]'``), one :class:`Worker` per actor, each
  with its own pipeline (``gpus_per_worker`` GPUs, or CPU); a local Ray is started unless
  ``ray_address`` names a cluster (or this process is already connected to one). The local one
  listens on 127.0.0.1 only (no dashboard); a joined cluster's security is its own (one warning). Workers write
  into ``out`` themselves, so on a cluster ``out`` and the scene files must be on a file system
  every node sees at the same path.

The same job gives the same pixels on every engine with the same settings on one kind of machine:
a job fixes everything that decides them, the seeds are per image (CPU ``torch.Generator``), every
worker runs the same :func:`sq2img.dataset.run_jobs` on ``threads`` torch threads over the same
chunks, so the same kernels run. Another thread count, batch size or CPU/GPU kind runs other
kernels, whose float sums round differently: the images then agree only up to a few levels in a few
pixels (docs/batch.md).
"""

import contextlib
import os
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from .dataset import run_jobs
from .errors import Sq2imgError, Sq2imgWarning
from .io import StrPath
from .render import Renderer
from .text import terminal_safe
from .views import Job, job_generator

RAY_WORKERS = 2  # the ray engine's default pool


@dataclass(frozen=True)
class EngineSettings:
    """How workers load models and run jobs.

    ``threads`` (torch threads per worker) and ``batch_size`` (images per diffusers call) are part of
    what decides CPU pixels, so every worker of every engine uses the same values; the rest does not
    change a job's pixels on one device kind. ``workers`` (default 1 local, 2 ray), ``gpus_per_worker``
    and ``ray_address`` are the ray engine's.
    """

    device: str = "auto"
    dtype: str = "auto"
    cpu_offload: bool = False
    offline: bool | None = None
    gl: str | None = None
    threads: int = 1
    workers: int | None = None
    gpus_per_worker: float = 0.0
    ray_address: str | None = None
    batch_size: int = 1

    def __post_init__(self):
        def whole(name, value, low):
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise Sq2imgError(f"`{name}` must be a whole number of at least {low}, got {value!r}")

        whole("threads", self.threads, 1)
        whole("batch_size", self.batch_size, 1)
        if self.workers is not None:
            whole("workers", self.workers, 1)
        gpus = self.gpus_per_worker
        if isinstance(gpus, bool) or not isinstance(gpus, (int, float)) or not 0 <= gpus <= 64:
            raise Sq2imgError(f"`gpus_per_worker` must be a number from 0 to 64 (0: CPU workers), got {gpus!r}")


@dataclass(frozen=True)
class Outcome:
    """A finished job: its rows, or the one-line error that stopped it."""

    job_hash: str
    rows: list | None = None
    error: str | None = None


def error_line(exc: BaseException) -> str:
    """One line for a failed job: our message, or the exception type and first line (out of memory, ...)."""
    if isinstance(exc, Sq2imgError):
        return terminal_safe(str(exc))
    first = str(exc).strip().splitlines()[0][:300] if str(exc).strip() else ""
    return terminal_safe(f"{type(exc).__name__}: {first}" if first else type(exc).__name__)


def chunks(jobs: Sequence[Job], batch_size: int) -> Iterator[list[Job]]:
    """Jobs in run order (by model, then as given), cut into chunks of one model and at most
    ``batch_size`` images (a job of more images is a chunk alone).

    A carry group (jobs linked by ``carry_from``, :func:`sq2img.views.carry_jobs`) is never cut: it is
    one chunk, whatever its images, so that one worker draws it in order and each job finds the
    images it carries from.
    """
    ordered = sorted(jobs, key=lambda job: repr(job.model_key))  # stable: file order within a model
    out: list[Job]
    out, images = [], 0
    for unit in carry_units(ordered):
        count = sum(job.num_images for job in unit)
        if out and (out[-1].model_key != unit[0].model_key or images + count > batch_size):
            yield out
            out, images = [], 0
        out.extend(unit)
        images += count
    if out:
        yield out


def carry_units(jobs: Sequence[Job]) -> list[list[Job]]:
    """``jobs`` as lists that run together: each carry group (linked by ``carry_from``), in order, at the place
    of its first job; every other job alone."""
    index = {job.hash: position for position, job in enumerate(jobs)}
    parent = list(range(len(jobs)))

    def root(position):
        while parent[position] != position:
            parent[position] = parent[parent[position]]
            position = parent[position]
        return position

    for position, job in enumerate(jobs):
        for source in job.carry_from:
            if source in index:  # a source finished earlier is read from the output folder
                parent[root(position)] = root(index[source])
    units: dict[int, list[Job]] = {}
    for position, job in enumerate(jobs):
        units.setdefault(root(position), []).append(job)
    return list(units.values())


class Worker:
    """Runs jobs into ``out`` with one renderer and the pipeline the jobs need, kept between jobs."""

    def __init__(self, out: StrPath, settings: EngineSettings):
        import torch

        self.out, self.settings, self._renderer = str(out), settings, None
        self._threads = torch.get_num_threads()  # restored by close (the local engine shares its process)
        torch.set_num_threads(settings.threads)

    def load(self, job_dict: dict[str, Any]) -> None:
        """Start the renderer and load the pipeline ``job_dict`` needs, without running it."""
        self._generator(job_dict)

    def _generator(self, job_dict):
        job = Job.from_dict(job_dict)
        if self._renderer is None:
            self._renderer = Renderer(self.settings.gl).__enter__()
        s = self.settings
        return job_generator(job, s.device, s.dtype, s.cpu_offload, s.offline, progress=False)

    def run(self, job_dicts: Sequence[dict[str, Any]]) -> list[Outcome]:
        """Run a chunk of jobs of one model (:func:`chunks`); an :class:`Outcome` per job."""
        jobs = [Job.from_dict(job_dict) for job_dict in job_dicts]
        try:
            generator = self._generator(job_dicts[0])
        except Exception as exc:  # noqa: BLE001 - any failure (a model missing, out of memory) is the jobs', not the batch's
            return [Outcome(job.hash, error=error_line(exc)) for job in jobs]
        results = run_jobs(jobs, self._renderer, generator, self.out, self.settings.batch_size)  # type: ignore[arg-type]  # load() started it
        return [
            Outcome(job.hash, error=error_line(result)) if isinstance(result, Exception) else Outcome(job.hash, result)
            for job, result in results
        ]

    def close(self) -> None:
        import torch

        if self._renderer is not None:
            self._renderer.__exit__(None, None, None)
            self._renderer = None
        torch.set_num_threads(self._threads)


class LocalEngine:
    """Jobs one chunk after another in this process; jobs that share a model are run together."""

    def __init__(self, out: StrPath, settings: EngineSettings):
        for name, value in (("ray_address", settings.ray_address), ("gpus_per_worker", settings.gpus_per_worker)):
            if value:
                raise Sq2imgError(f"`{name}` is a setting of the ray engine; the local engine runs in this process")
        if settings.workers not in (None, 1):
            raise Sq2imgError(f"the local engine is one worker, got `workers` {settings.workers}; use the ray engine")
        self.worker, self.batch_size = Worker(out, settings), settings.batch_size

    def warm_up(self, job: Job) -> None:
        """Load the pipeline ``job`` needs (for timing runs without the load)."""
        self.worker.load(job.to_dict())

    def run(self, jobs: Sequence[Job]) -> Iterator[Outcome]:
        for chunk in chunks(jobs, self.batch_size):
            yield from self.worker.run([job.to_dict() for job in chunk])

    def close(self) -> None:
        self.worker.close()


LOOPBACK = "127.0.0.1"
JOINED_CLUSTER = (
    "joining the Ray cluster at {}: who can reach it and run code on it is that cluster's own security"
    " (sq2img only secures the clusters it starts, which listen on 127.0.0.1)"
)
SINGLE_MACHINE = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"  # Ray's switch: 0 keeps 127.0.0.1 as the node address


@contextlib.contextmanager
def _single_machine_ray():
    """Within the block, Ray starts a single-machine cluster whose servers all listen on 127.0.0.1.

    Ray replaces a node address of 127.0.0.1 by the machine's routable one unless clusters are
    switched off (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, read once when Ray is imported): the
    variable is set for the processes it starts (GCS, raylet, agents; workers inherit the raylet's),
    and Ray's copy of it for this process.
    """
    from ray._private import ray_constants  # no public switch: checked by tests/test_hostile_inputs.py

    saved_env, saved = os.environ.get(SINGLE_MACHINE), ray_constants.ENABLE_RAY_CLUSTER
    os.environ[SINGLE_MACHINE], ray_constants.ENABLE_RAY_CLUSTER = "0", False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved
        if saved_env is None:
            os.environ.pop(SINGLE_MACHINE, None)
        else:
            os.environ[SINGLE_MACHINE] = saved_env


RAY_MISSING = "the ray engine needs Ray: pip install 'sq2img[ray]' (or pip install ray), or use --engine local"


class RayEngine:
    """A pool of Ray actors, each a :class:`Worker` with its own loaded pipeline (kept across jobs)."""

    def __init__(self, out: StrPath, settings: EngineSettings):
        try:
            import ray
        except ImportError:
            raise Sq2imgError(RAY_MISSING) from None

        workers = settings.workers or RAY_WORKERS
        self._ray, self._started, self.batch_size = ray, False, settings.batch_size
        if not ray.is_initialized():
            self._connect(settings, workers)
        self._check_resources(workers, settings.gpus_per_worker)
        actor = ray.remote(num_cpus=1, num_gpus=settings.gpus_per_worker or 0)(Worker)
        worker_settings = EngineSettings(**{**asdict(settings), "workers": workers})
        self._new_actor = lambda: actor.remote(str(out), worker_settings)
        self._actors = [self._new_actor() for _ in range(workers)]

    def _connect(self, settings, workers):
        ray = self._ray
        passed = ("HF_HUB_OFFLINE", "PYOPENGL_PLATFORM", "SQ2IMG_GL", "SQ2IMG_PROMPTS")
        passed += () if settings.ray_address else ("PYTHONPATH",)  # this machine's paths: a local Ray only
        env = {key: os.environ[key] for key in passed if key in os.environ}
        options = {"runtime_env": {"env_vars": env}, "log_to_driver": False, "logging_level": "ERROR"}
        try:
            if settings.ray_address:
                warnings.warn(JOINED_CLUSTER.format(terminal_safe(settings.ray_address)), Sq2imgWarning, stacklevel=2)
                ray.init(address=settings.ray_address, **options)
            else:  # a local cluster just big enough for the pool (Ray finds this machine's GPUs), loopback only
                with _single_machine_ray():
                    ray.init(num_cpus=workers, _node_ip_address=LOOPBACK, include_dashboard=False, **options)
        except ConnectionError as exc:
            raise Sq2imgError(
                f"`ray_address` {settings.ray_address!r}: no Ray cluster there ({error_line(exc)})"
            ) from None
        self._started = True

    def _check_resources(self, workers, gpus_per_worker):
        """Refuse a pool the cluster cannot place (its actors would wait forever)."""
        resources = self._ray.cluster_resources()
        needs = {"CPU": workers, "GPU": workers * gpus_per_worker}
        for kind, needed in needs.items():
            if needed > resources.get(kind, 0):
                self.close()
                raise Sq2imgError(
                    f"{workers} workers need {needed:g} {kind}s (1 CPU each, `gpus_per_worker` {gpus_per_worker:g}"
                    f" GPUs each); the Ray cluster has {resources.get(kind, 0):g}: lower `workers` or add nodes"
                )

    def warm_up(self, job: Job) -> None:
        """Load the pipeline ``job`` needs in every worker (for timing runs without the load)."""
        self._ray.get([actor.load.remote(job.to_dict()) for actor in self._actors])  # type: ignore[attr-defined]  # Ray actors

    def run(self, jobs: Sequence[Job]) -> Iterator[Outcome]:
        """Each idle worker takes the next chunk; a worker that dies (killed, out of host memory) fails its
        chunk's jobs and is replaced, so the batch goes on."""
        ray = self._ray
        pending = list(chunks(jobs, self.batch_size))[::-1]  # popped from the end: in order
        running: dict[Any, tuple[Any, list[Job]]]
        running, idle = {}, list(self._actors)
        while pending or running:
            while idle and pending:
                actor, chunk = idle.pop(), pending.pop()
                running[actor.run.remote([job.to_dict() for job in chunk])] = (actor, chunk)  # type: ignore[attr-defined]  # Ray actor
            (ready,), _ = ray.wait(list(running), num_returns=1)
            actor, chunk = running.pop(ready)
            try:
                outcomes = ray.get(ready)
            except ray.exceptions.RayError as exc:
                outcomes = [Outcome(job.hash, error=f"the worker died: {error_line(exc)}") for job in chunk]
                self._actors.remove(actor)
                actor = self._new_actor()
                self._actors.append(actor)
            idle.append(actor)
            yield from outcomes

    def close(self) -> None:
        for actor in getattr(self, "_actors", []):
            self._ray.kill(actor)
        self._actors = []
        if self._started:
            self._ray.shutdown()
            self._started = False


ENGINES: dict[str, type[LocalEngine] | type[RayEngine]] = {"local": LocalEngine, "ray": RayEngine}


def get_engine(name: str, out: StrPath, settings: EngineSettings) -> LocalEngine | RayEngine:
    """A started engine by name (see :data:`ENGINES`)."""
    if name not in ENGINES:
        raise Sq2imgError(f"unknown engine {name!r}; use one of {', '.join(ENGINES)}")
    return ENGINES[name](out, settings)
