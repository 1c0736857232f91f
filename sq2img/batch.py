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

Scene paths are relative to the job file's folder. Problems are collected for the whole file, each
as ``FILE:LINE: problem`` (TOML: ``FILE: key: problem``), before anything renders.
"""

import dataclasses
import json
import tomllib
from pathlib import Path

from .dataset import dataset_folders, finished_rows, write_metadata
from .engines import EngineSettings, get_engine
from .errors import Sq2imgError
from .io import atomic_write_text, output_folder, read_text, remove_stale_temporaries
from .render.conditions import get_condition
from .styles import get_style
from .views import Job, job_init_image, load_job_scene, plan

GRID_KEYS = {"scenes": "scene", "cameras": "camera", "prompts": "prompt", "styles": "style", "seeds": "seed"}
NOT_OPTIONS = ("scene", "scene_sha256", "camera", "camera_record", "prompt", "style", "seed", "conditions", "stem")
OPTION_KEYS = tuple(
    f.name for f in dataclasses.fields(Job) if f.name not in NOT_OPTIONS and f.name != "init_image_sha256"
)
"""The :class:`~sq2img.views.Job` fields a sweep or short entry gives one value for all its jobs."""
MAX_JOBS = 1_000_000


class JobFileError(Sq2imgError):
    """A job file with problems; ``problems`` lists one line each."""

    def __init__(self, problems):
        self.problems = problems
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        super().__init__(problems[0] + more)


def parse_conditions(value, default_scale=1.0):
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


def _entry_jobs(entry, folder, source):
    """The jobs of one short entry or sweep (a dict of grid lists and options)."""
    entry = dict(entry)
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
    # a list holds one unit set per entry (a table, a list of names or "depth:1.0,seg:0.5"); else one set
    units = [parse_conditions(value) for value in (conditions if isinstance(conditions, list) else [conditions])]
    size = entry.pop("size", None)
    if entry.get("init_image") is not None:
        entry["init_image"] = _job_file_path(entry["init_image"], folder, "init_image")
    unknown = sorted(set(entry) - set(OPTION_KEYS))
    if unknown:
        raise Sq2imgError(
            f"unknown key {unknown[0]!r}; known: {', '.join(sorted([*GRID_KEYS, 'conditions', 'size', *OPTION_KEYS]))}"
        )
    return plan(scenes, conditions=units, size=size, **grid, **entry)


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
    jobs, problems = [], []
    folder = path.parent
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        where = f"{path}:{number}"
        try:
            data = json.loads(line)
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
                if job.init_image is not None:
                    job_init_image(job)
                jobs.append((number, job))
            elif isinstance(data, dict):
                jobs.extend((number, job) for job in _entry_jobs(_short_entry(data), folder, where))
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
    except tomllib.TOMLDecodeError as exc:
        return [], [f"{path}: not TOML ({exc})"]
    try:
        return [(None, job) for job in _entry_jobs(data, path.parent, str(path))], []
    except Sq2imgError as exc:
        return [], [f"{path}: {exc}"]


def read_jobs(path):
    """The jobs of a job file, as ``[(line or None, Job)]``; :class:`JobFileError` lists every problem."""
    path = Path(path)
    text = read_text(path, "job file")
    if path.suffix == ".toml":
        jobs, problems = _read_toml(path, text)
    elif path.suffix in (".jsonl", ".ndjson", ".json"):
        jobs, problems = _read_jsonl(path, text)
    else:
        raise Sq2imgError(f"{path}: a job file is .jsonl (one job per line) or .toml (a sweep)")
    if problems:
        raise JobFileError(problems)
    if not jobs:
        raise Sq2imgError(f"{path}: no jobs")
    if len(jobs) > MAX_JOBS:
        raise Sq2imgError(f"{path}: {len(jobs)} jobs; at most {MAX_JOBS} per file: split it")
    return jobs


def unique_jobs(jobs):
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

    def __init__(self, done, skipped, failed, images, seconds):
        self.done, self.skipped, self.failed, self.images, self.seconds = done, skipped, failed, images, seconds

    @property
    def images_per_minute(self):
        return 60.0 * self.images / self.seconds if self.seconds > 0 else 0.0

    def line(self):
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


def run_batch(jobs, out, engine="local", settings=None, progress=True, log=print):
    """Run ``[(line, Job)]`` into the dataset folder ``out`` (:mod:`sq2img.dataset`), resumably.

    Jobs whose outputs exist and verify are skipped; each failing job goes to ``OUT/failed.jsonl``
    with its line and error, and the others go on. ``OUT/metadata.jsonl`` is rewritten from every
    finished job at the end (also after an interrupt). Returns a :class:`Summary`.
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
                                (tqdm.write if progress else log)(f"{where} ({job.name}) failed: {outcome.error}")
                            else:
                                rows[job.hash] = outcome.rows
                                images += len(outcome.rows)
                            bar.update()
                finally:
                    runner.close()
        finally:
            write_metadata(out, [row for job_rows in rows.values() for row in job_rows])
            _write_failed(out, failures)
    return Summary(len(rows) - skipped, skipped, len(failures), images, time.monotonic() - start)
