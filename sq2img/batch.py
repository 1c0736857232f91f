"""Batch generation: job files, checked whole before any work, run resumably into a dataset folder.

A job file is either

* JSONL (``.jsonl``): one JSON object per line. A line with a ``camera_record`` is a full
  :class:`~sq2img.views.Job` (as ``--dry-run --write-jobs`` writes them); any other line is a
  short entry expanded like a sweep of one value each: ``{"scene": "room.sq.json", "camera":
  "orbit 4", "prompt": "...", "seed": 3, "conditions": {"depth": 1.0}, "steps": 20}``.
* a TOML sweep (``.toml``): lists ``scenes``, ``cameras``, ``prompts``, ``styles``, ``seeds`` and
  ``conditions`` expand as a grid (scenes x cameras x prompts x styles x seeds x conditions,
  like A1111's X/Y/Z plot; ``conditions`` lists ControlNet unit sets, each a table
  ``{depth = 1.0, seg = 0.5}``, a list of names or a string ``"depth:1.0,seg:0.5"``); every
  other key (``steps``, ``size``, ``model``, ``controlnets``, ``loras``, ...) is one value for all jobs.

``carry = true`` (with ``carry_strength``, 0 to 1) in a sweep or short entry makes its views of one
scene agree: the jobs that differ only in camera form a carry group over the whole file
(:func:`sq2img.views.carry_jobs`), each carrying from the group's jobs before it; a group runs in
order on one worker (:func:`sq2img.engines.chunks`).

Scene paths are relative to the job file's folder. Problems are collected for the whole file, each
as ``FILE:LINE: problem`` (TOML: ``FILE: key: problem``), before anything renders.
"""

import dataclasses
import json
import tomllib
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

from .dataset import check_not_an_output, dataset_folders, finished_rows, write_metadata
from .engines import EngineSettings, get_engine
from .errors import Sq2imgError, reason
from .io import StrPath, atomic_write_text, check_not_an_input, output_folder, read_text, remove_stale_temporaries
from .limits import MAX_JOB_FILE_BYTES, MAX_VIEWS, check_number, check_prompt
from .render.conditions import get_condition
from .scene import loads_bounded
from .styles import get_style
from .text import terminal_safe
from .views import Job, carry_jobs, job_init_image, load_job_scene, parse_camera_spec, plan, scene_and_hash

GRID_KEYS = {"scenes": "scene", "cameras": "camera", "prompts": "prompt", "styles": "style", "seeds": "seed"}
NOT_OPTIONS = (
    "scene",
    "scene_sha256",
    "camera",
    "camera_record",
    "prompt",
    "style",
    "seed",
    "conditions",
    "stem",
    "carry_from",
)
OPTION_KEYS = tuple(
    f.name for f in dataclasses.fields(Job) if f.name not in NOT_OPTIONS and f.name != "init_image_sha256"
)
"""The :class:`~sq2img.views.Job` fields a sweep or short entry gives one value for all its jobs."""
MAX_JOBS = 1_000_000


class JobFileError(Sq2imgError):
    """A job file with problems; ``problems`` lists one line each."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        super().__init__(problems[0] + more)


def parse_conditions(value: object, default_scale: float = 1.0) -> dict[str, float]:
    """``{"depth": 1.0}``, ``["depth", "seg"]`` or ``"depth:1.0,seg:0.5"`` -> ``{condition: scale}``."""
    if isinstance(value, str):
        value = [part.strip() for part in value.split(",") if part.strip()]
    if isinstance(value, list):
        units = {}
        for item in value:
            if not isinstance(item, str):
                raise Sq2imgError(f"`conditions`: {item!r} is not a condition name")
            name, _, scale = item.partition(":")
            try:
                units[name.strip()] = float(scale) if scale else default_scale
            except ValueError:
                raise Sq2imgError(f"`conditions`: {item!r}: the scale after ':' must be a number") from None
        value = units
    if not isinstance(value, dict) or not value:
        raise Sq2imgError('`conditions` must be e.g. {"depth": 1.0}, ["depth", "seg"] or "depth:1.0,seg:0.5"')
    for name, scale in value.items():
        get_condition(name)
        if isinstance(scale, bool) or not isinstance(scale, (int, float)):
            raise Sq2imgError(f"`conditions`: the scale of {name} must be a number, got {scale!r}")
    return {name: float(scale) for name, scale in value.items()}


def _entry_jobs(entry, folder, source, budget=MAX_JOBS):
    """The jobs of one short entry or sweep (a dict of grid lists and options), at most ``budget`` of them
    (the grid's size is counted from its lists before a job is built), and its carry strength (None when
    it does not carry)."""
    entry = dict(entry)
    carry, strength = entry.pop("carry", False), entry.pop("carry_strength", None)
    if not isinstance(carry, bool):
        raise Sq2imgError(f"`carry` must be true or false, got {carry!r}")
    if strength is not None and not carry:
        raise Sq2imgError("`carry_strength` is the strength of `carry`; add `carry = true` or drop it")
    strength = check_number(0.0 if strength is None else strength, "carry_strength", 0.0, 1.0) if carry else None
    if not entry.get("scenes"):
        raise Sq2imgError("no `scene`: name the scene file (relative to the job file)")
    scenes = [_job_file_path(scene, folder, "scene") for scene in entry.pop("scenes")]
    grid = {key: entry.pop(key, [None]) for key in ("cameras", "prompts", "styles", "seeds")}
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise Sq2imgError(f"`{key}` must be a non-empty list")
    for seed in grid["seeds"]:
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise Sq2imgError(f"`seed` must be a whole number, got {seed!r}")
    if grid["styles"] != [None]:
        for style in grid["styles"]:
            get_style(style)
    conditions = entry.pop("conditions", [{"depth": 1.0}])
    conditions = conditions if isinstance(conditions, list) else [conditions]
    _check_grid_size(scenes, grid, len(conditions), budget)
    for prompt in grid["prompts"]:
        check_prompt(prompt, "prompt", allow_none=True)
    check_prompt(entry.get("negative_prompt"), "negative_prompt", allow_none=True)
    # a list holds one unit set per entry (a table, a list of names or "depth:1.0,seg:0.5"); else one set
    units = [parse_conditions(value) for value in conditions]
    size = entry.pop("size", None)
    if entry.get("init_image") is not None:
        entry["init_image"] = _job_file_path(entry["init_image"], folder, "init_image")
    unknown = sorted(set(entry) - set(OPTION_KEYS))
    if unknown:
        raise Sq2imgError(
            f"unknown key {unknown[0]!r}; known:"
            f" {', '.join(sorted([*GRID_KEYS, 'carry', 'conditions', 'size', *OPTION_KEYS]))}"
        )
    jobs = plan(scenes, conditions=units, size=size, **grid, **entry)
    if strength is not None:
        carry_jobs(jobs, strength)  # checked here, so that a problem names its line; grouped over the file later
    return jobs, strength


def _check_grid_size(scenes, grid, condition_sets, budget):
    """Refuse a grid of more than ``budget`` jobs, counted from its lists (``orbit N`` is N views, ``all``
    a scene's cameras), before any is built: 36 M jobs are gigabytes of objects."""

    def views(spec, scene_file):
        chosen = parse_camera_spec(spec) if spec is not None else {}
        if chosen.get("all_cameras"):
            return max(len(scene_and_hash(scene_file)[0].cameras), 1)
        return min(max(int(chosen.get("orbit", 1)), 1), MAX_VIEWS + 1)  # more views are refused when planned

    count = sum(sum(views(spec, scene) for spec in grid["cameras"]) for scene in scenes)
    for key in ("prompts", "styles", "seeds"):
        count *= len(grid[key])
    count *= condition_sets
    if count > budget:
        left = f"the {budget} left of " if budget < MAX_JOBS else ""
        raise Sq2imgError(
            f"the grid makes {count} jobs, more than {left}the {MAX_JOBS} a job file may make; split it into files"
        )


def _job_file_path(name, folder, key):
    """A file named in a job file (relative to its folder) as an absolute path, so jobs written by
    ``--write-jobs`` work from any folder."""
    if not isinstance(name, str) or not name:
        raise Sq2imgError(f"`{key}` must be a file name, got {name!r}")
    path = Path(name) if Path(name).is_absolute() else folder / name
    if not path.is_file():
        raise Sq2imgError(f"{key} {name}: no such file (paths are relative to the job file's folder)")
    return str(path.resolve())


def _short_entry(data):
    """A JSONL short entry as a sweep of single values."""
    entry = dict(data)
    for plural, singular in GRID_KEYS.items():
        if singular in entry:
            entry[plural] = [entry.pop(singular)]
    if "conditions" in entry:
        entry["conditions"] = [entry["conditions"]]
    return entry


def _read_jsonl(path, text):
    jobs, problems, styles_seen = [], [], set()
    folder = path.parent
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if len(jobs) > MAX_JOBS:
            problems.append(f"{path}:{number}: more than {MAX_JOBS} jobs above this line; split the file")
            break
        where = f"{path}:{number}"
        try:
            data = loads_bounded(line, "job")
            if isinstance(data, dict) and "camera_record" in data:
                job = Job.from_dict(data, where)
                relative = {
                    key: str(folder / value)
                    for key in ("scene", "init_image")
                    if (value := getattr(job, key)) and not Path(value).is_absolute()
                }
                if relative:
                    job = Job.from_dict({**data, **relative}, where)
                load_job_scene(job)  # exists, parses, unchanged
                if job.style is not None and job.style not in styles_seen:
                    get_style(job.style)  # a known preset (read once per name)
                    styles_seen.add(job.style)
                if job.init_image is not None:
                    job_init_image(job)
                jobs.append((number, job, None))
            elif isinstance(data, dict):
                entry_jobs, strength = _entry_jobs(_short_entry(data), folder, where, MAX_JOBS - len(jobs))
                jobs.extend((number, job, strength) for job in entry_jobs)
            else:
                raise Sq2imgError("a job line is a JSON object")
        except json.JSONDecodeError as exc:
            problems.append(f"{where}: not JSON ({exc.msg} at column {exc.colno})")
        except Sq2imgError as exc:
            message = str(exc)
            problems.append(message if message.startswith(where) else f"{where}: {message}")
    return jobs, problems


def _read_toml(path, text):
    try:
        data = tomllib.loads(text)
    except RecursionError:
        return [], [f"{path}: TOML nested too deeply to be a sweep; check the file"]
    except ValueError as exc:  # TOMLDecodeError, or an integer of over 4300 digits
        return [], [f"{path}: not TOML ({reason(exc, 120)})"]
    try:
        jobs, strength = _entry_jobs(data, path.parent, str(path))
        return [(None, job, strength) for job in jobs], []
    except Sq2imgError as exc:
        return [], [f"{path}: {exc}"]


def read_jobs(path: StrPath) -> list[tuple[int | None, Job]]:
    """The jobs of a job file, as ``[(line or None, Job)]``; :class:`JobFileError` lists every problem."""
    path = Path(path)
    text = read_text(path, "job file", MAX_JOB_FILE_BYTES)
    if path.suffix == ".toml":
        jobs, problems = _read_toml(path, text)
    elif path.suffix in (".jsonl", ".ndjson", ".json"):
        jobs, problems = _read_jsonl(path, text)
    else:
        raise Sq2imgError(f"{path}: a job file is .jsonl (one job per line) or .toml (a sweep)")
    jobs = _carried(jobs)
    problems += _carry_problems(jobs, path)
    if problems:
        raise JobFileError(problems)
    if not jobs:
        raise Sq2imgError(f"{path}: no jobs")
    refuse_shared_outputs(path, jobs)
    if len(jobs) > MAX_JOBS:
        raise Sq2imgError(f"{path}: {len(jobs)} jobs; at most {MAX_JOBS} per file: split it")
    return jobs


def refuse_shared_outputs(path: StrPath, jobs: Sequence[tuple[int | None, Job]]) -> None:
    """Refuse two different jobs that would write one image (same ``stem``, overlapping seeds), naming both
    lines: each run would overwrite the other's image and neither would ever count as done."""
    by_name: dict[str, dict[str, tuple[int | None, Job]]] = {}
    for line, job in jobs:
        by_name.setdefault(job.name, {}).setdefault(job.hash, (line, job))  # a repeated job is one job
    problems = []
    for name, named in by_name.items():
        reach = None  # (end seed, line) of the job reaching furthest so far, in seed order
        for line, job in sorted(named.values(), key=lambda item: item[1].seed):
            if reach is not None and job.seed < reach[0]:
                problems.append(
                    f"{path}:{line or '?'}: writes images/{terminal_safe(name)}_seed{job.seed}.png as line"
                    f" {reach[1] or '?'} does, with other values; give one of them another `stem`"
                )
            if reach is None or job.seed + job.num_images > reach[0]:
                reach = (job.seed + job.num_images, line)
    if problems:
        raise JobFileError(problems)


def check_jobs_target(target: StrPath, job_file: StrPath, jobs: Sequence[tuple[int | None, Job]], out: StrPath) -> None:
    """Refuse writing expanded jobs (``--write-jobs``) over an input (the job file, a scene or init image
    of its ``[(line, Job)]``) or over a file a batch into ``out`` writes."""
    inputs = {Path(job_file): "job"}
    for _, job in jobs:
        inputs.setdefault(Path(job.scene), "scene")  # type: ignore[arg-type]  # batch jobs are of scene files
        if job.init_image is not None:
            inputs.setdefault(Path(job.init_image), "init image")
    for path, what in inputs.items():
        check_not_an_input(target, {what: path}, "`write_jobs` file")
    check_not_an_output(target, out, "jobs file to write")


def _carried(entries):
    """``[(line, job, carry strength or None)]`` -> ``[(line, job)]``: the jobs that asked to carry (with one
    strength) made carry groups over the whole file, in file order (:func:`sq2img.views.carry_jobs`)."""
    jobs = [(line, job) for line, job, _ in entries]
    for strength in dict.fromkeys(strength for _, _, strength in entries if strength is not None):
        chosen = [index for index, (_, _, wanted) in enumerate(entries) if wanted == strength]
        for index, job in zip(chosen, carry_jobs([entries[i][1] for i in chosen], strength), strict=True):
            jobs[index] = (entries[index][0], job)
    return jobs


def _carry_problems(jobs, path):
    """A job's ``carry_from`` must name jobs of its scene before it in the file (so one run can draw them first)."""
    earlier, problems = {}, []
    for line, job in jobs:
        where = f"{path}:{line}" if line else str(path)
        for digest in job.carry_from:
            source = earlier.get(digest)
            if source is None:
                problems.append(
                    f"{where}: `carry_from` names job {digest[:12]}, which is not a job before it in this file;"
                    " put the jobs it carries from first (as --write-jobs writes them)"
                )
            elif (source.scene_sha256, source.num_images) != (job.scene_sha256, job.num_images):
                problems.append(
                    f"{where}: `carry_from` names job {digest[:12]} of another scene or image count;"
                    " a job carries from views of its own scene drawn with as many images"
                )
        earlier[job.hash] = job
    return problems


def unique_jobs(jobs: Iterable[tuple[int | None, Job]]) -> list[tuple[int | None, Job]]:
    """Drop repeated jobs (same hash), keeping the first; ``[(line, Job)]``."""
    seen, out = set(), []
    for line, job in jobs:
        if job.hash not in seen:
            seen.add(job.hash)
            out.append((line, job))
    return out


# -- running -------------------------------------------------------------------------------------
class Summary:
    """Counts and speed of a batch run."""

    def __init__(self, done: int, skipped: int, failed: int, images: int, seconds: float):
        self.done, self.skipped, self.failed, self.images, self.seconds = done, skipped, failed, images, seconds

    @property
    def images_per_minute(self) -> float:
        return 60.0 * self.images / self.seconds if self.seconds > 0 else 0.0

    def line(self) -> str:
        return (
            f"{self.done} done, {self.skipped} skipped, {self.failed} failed;"
            f" {self.images} images in {self.seconds:.1f} s ({self.images_per_minute:.1f} images/minute)"
        )


def _write_failed(out, failures):
    path = Path(out) / "failed.jsonl"
    if failures:
        atomic_write_text(path, "".join(json.dumps(entry) + "\n" for entry in failures))
    elif path.exists():
        path.unlink()  # this run redid them all


def run_batch(
    jobs: Sequence[tuple[int | None, Job]],
    out: Path,
    engine: str = "local",
    settings: EngineSettings | None = None,
    progress: bool = True,
    log: Callable[[str], object] = print,
) -> Summary:
    """Run ``[(line, Job)]`` into the dataset folder ``out`` (:mod:`sq2img.dataset`), resumably.

    Jobs whose outputs exist and verify are skipped; each failing job goes to ``OUT/failed.jsonl``
    with its line and error, and the others go on. Every finished job's rows are merged into
    ``OUT/metadata.jsonl`` by image at the end (also after an interrupt), keeping those of earlier
    runs. Returns a :class:`Summary`.
    """
    import time

    from tqdm.auto import tqdm

    settings = settings or EngineSettings()
    jobs = unique_jobs(jobs)
    with output_folder(out):
        for folder in dataset_folders(out):  # what a killed run left half-written goes, even with nothing to do
            remove_stale_temporaries(folder)
        rows, todo = {}, []
        for line, job in jobs:
            found = finished_rows(out, job)
            if found is None:
                todo.append((line, job))
            else:
                rows[job.hash] = found
        skipped, failures, images = len(rows), [], 0
        lines = {job.hash: (line, job) for line, job in todo}
        start = time.monotonic()
        try:
            if todo:
                runner = get_engine(engine, out, settings)
                try:
                    with tqdm(total=len(todo), desc=f"batch ({engine})", unit="job", disable=not progress) as bar:
                        for outcome in runner.run([job for _, job in todo]):
                            line, job = lines[outcome.job_hash]
                            if outcome.error is not None:
                                where = f"line {line}" if line else "job"
                                failures.append({"line": line, "job": job.to_dict(), "error": outcome.error})
                                _write_failed(out, failures)
                                message = terminal_safe(f"{where} ({job.name}) failed: {outcome.error}")
                                (tqdm.write if progress else log)(message)
                            else:
                                rows[job.hash] = outcome.rows  # type: ignore[assignment]  # no error: rows
                                images += len(outcome.rows)  # type: ignore[arg-type]  # as above
                            bar.update()
                finally:
                    runner.close()
        finally:
            write_metadata(out, [row for job_rows in rows.values() for row in job_rows])
            _write_failed(out, failures)
    return Summary(len(rows) - skipped, skipped, len(failures), images, time.monotonic() - start)
