"""The ``batch`` command: a job file run into a dataset folder, resumably, on a local or Ray engine."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any

from ..devices import DEVICES, DTYPES, resolve_placement
from ..io import atomic_write_text
from ..text import terminal_safe
from .common import WarningLines, add_gl_option, add_threads_option, echo

if TYPE_CHECKING:
    import argparse


def add_batch_parser(sub: Any) -> None:
    from ..engines import ENGINES

    p = sub.add_parser(
        "batch",
        help="run a job file (.jsonl jobs or a .toml sweep) into a dataset folder, resumably;"
        " exit 1 when some jobs failed (OUT/failed.jsonl)",
    )
    p.add_argument("jobs", help="job file: .jsonl (one job per line) or .toml (a sweep); see docs/batch.md")
    p.add_argument("-o", "--out", required=True, help="dataset folder (images/, conditions/, metadata.jsonl)")
    p.add_argument("--dry-run", action="store_true", help="check the file, print the job count and the first jobs")
    p.add_argument("--write-jobs", metavar="FILE", help="with --dry-run: write the expanded jobs as JSONL")
    p.add_argument("--engine", choices=tuple(ENGINES), default="local", help="local (default) or ray")
    p.add_argument("--workers", type=int, help="ray: pipelines in parallel, one per actor (default 2)")
    p.add_argument("--gpus-per-worker", type=float, default=0.0, help="ray: GPUs per worker (default 0: CPU)")
    p.add_argument(
        "--ray-address", metavar="ADDR", help="ray: an existing cluster, auto or HOST:6379 (default: start one here)"
    )
    add_threads_option(p, default=1, default_text="1 per worker of either engine; CPU pixels depend on it")
    p.add_argument(
        "--batch-size",
        type=int,
        default=1,
        help="images per diffusers call (default 1); pixels as one at a time up to rounding (docs/batch.md)",
    )
    p.add_argument("--device", choices=DEVICES, default="auto", help="default: auto (cuda, mps, cpu)")
    p.add_argument("--dtype", choices=DTYPES, default="auto", help="default: auto (fp16 on GPU, fp32 on CPU)")
    p.add_argument("--cpu-offload", action="store_true", help="keep models on the CPU, each moved to the GPU to run")
    p.add_argument("--offline", action="store_true", default=None, help="never download (as HF_HUB_OFFLINE=1)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    add_gl_option(p)
    p.set_defaults(func=_cmd_batch)


def _cmd_batch(args: argparse.Namespace) -> int:
    import json

    from ..batch import JobFileError, read_jobs, run_batch, unique_jobs
    from ..dataset import check_not_an_output
    from ..engines import EngineSettings

    if not args.dry_run:
        check_not_an_output(args.jobs, args.out)
    try:
        jobs = unique_jobs(read_jobs(args.jobs))
    except JobFileError as exc:
        for problem in exc.problems:
            print(f"sq2img: error: {terminal_safe(problem)}", file=sys.stderr)
        return 2
    if args.dry_run:
        carried = sum(1 for _, job in jobs if job.carry_from)
        carrying = f", {carried} of them carrying from earlier views (carry)" if carried else ""
        echo(f"{args.jobs}: {len(jobs)} jobs, {sum(job.num_images for _, job in jobs)} images{carrying}")
        for _, job in jobs[:5]:
            carry = f", carries from {len(job.carry_from)}" if job.carry_from else ""
            echo(f"  {job.name}: {job.camera}, seed {job.seed}, {job.prompt[:60]!r}, {dict(job.conditions)}{carry}")
        if args.write_jobs:
            from ..batch import check_jobs_target

            check_jobs_target(args.write_jobs, args.jobs, jobs, args.out)
            atomic_write_text(args.write_jobs, "".join(json.dumps(job.to_dict()) + "\n" for _, job in jobs))
            echo(f"wrote {args.write_jobs}")
        return 0
    if args.engine == "local":  # ray workers may have GPUs this machine lacks
        resolve_placement(args.device, args.dtype, args.cpu_offload)
    settings = EngineSettings(
        args.device,
        args.dtype,
        args.cpu_offload,
        args.offline,
        args.gl,
        args.threads,
        args.workers,
        args.gpus_per_worker,
        args.ray_address,
        args.batch_size,
    )
    with WarningLines():
        summary = run_batch(jobs, args.out, args.engine, settings, progress=not args.quiet, log=echo)
    echo(f"{args.out}: {summary.line()}")
    return 1 if summary.failed else 0
