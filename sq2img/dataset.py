"""The dataset layout of a batch run, loadable with ``datasets.load_dataset("imagefolder", data_dir=OUT)``.

::

    OUT/images/<job>_seed<n>.png              generated images (sq2img metadata in each PNG)
    OUT/images/<job>_seed<n>_carried.png      a carried job's layer: what it kept of earlier jobs' images
    OUT/conditions/depth16/<view>.png          uint16 depth, millimetres (0: background)
    OUT/conditions/control/<view>.png          the depth ControlNet image
    OUT/conditions/normal/<view>.png           camera-space normals as RGB
    OUT/conditions/seg/<view>.png              ADE20K-coloured semantic segmentation
    OUT/conditions/instances/<view>.png        uint16 instance indices (see the row's ``objects``)
    OUT/metadata.jsonl                        one row per image (``file_name`` first, as imagefolder wants)
    OUT/failed.jsonl                          jobs that failed, with their error
    OUT/.jobs/<hash>.json                     each finished job's rows (the resume record)

``<job>`` is :attr:`Job.name <sq2img.views.Job.name>` (named by the job's hash), ``<view>`` its
:attr:`~sq2img.views.Job.view_name`: jobs of one view (other seeds, prompts) share its labels.

Every file is written atomically; a job counts as done only once its ``.jobs`` record is written,
after its images, and only while each image still carries the job's hash (:func:`finished_rows`).
"""

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from .errors import Sq2imgError
from .io import StrPath, atomic_write_text, make_folder
from .metadata import open_image, read_metadata
from .render import Renderer
from .render.conditions import condition_array
from .render.outputs import camera_record, depth_millimetres, instance_record, save_png
from .views import CarrySource, Job, View, draw_carried, draw_many, render_view, save_images, view_source

if TYPE_CHECKING:
    from .generation import Generator

CONDITION_FOLDERS = ("depth16", "control", "normal", "seg", "instances")
RECORDS = ".jobs"


def dataset_folders(out: Path) -> list[Path]:
    """The folders of the layout under ``out`` (existing or not)."""
    out = Path(out)
    return [out / "images", *(out / "conditions" / name for name in CONDITION_FOLDERS), out / RECORDS]


def check_not_an_output(path: StrPath, out: StrPath, what: str = "job file") -> None:
    """Refuse an input file that a run into the dataset folder ``out`` would overwrite or delete:
    ``metadata.jsonl``, ``failed.jsonl`` or anything under the layout's folders."""
    path, out = Path(path).resolve(), Path(out).resolve()
    owned = [out / "metadata.jsonl", out / "failed.jsonl"]
    if path in owned or any(path.is_relative_to(folder.resolve()) for folder in dataset_folders(out)):
        raise Sq2imgError(
            f"{path}: the {what} is one of the files a batch into {out} writes; move it out of the dataset folder"
        )


def job_record_path(out: StrPath, job: Job) -> Path:
    return Path(out) / RECORDS / f"{job.hash}.json"


def _condition_arrays(result, encoding):
    """``{folder: array}`` of a rendered view: the training labels, whatever the job's ControlNets are."""
    arrays = {
        "depth16": depth_millimetres(result.depth),
        "control": condition_array(result, "depth", encoding=encoding),
        "seg": condition_array(result, "seg"),
        "instances": np.asarray(result.instances, dtype=np.uint16),
    }
    if result.normals is not None:
        arrays["normal"] = condition_array(result, "normal")
    return arrays


def write_view(view: View, out: StrPath) -> dict[str, str]:
    """Write a rendered :class:`~sq2img.views.View`'s condition images; their names relative to ``out``."""
    files = {}
    job = cast(Job, view.job)  # a dataset view is a job's
    for folder, array in _condition_arrays(view.result, job.encoding).items():
        name = f"conditions/{folder}/{job.view_name}.png"
        make_folder(Path(out) / "conditions" / folder)
        save_png(Path(out) / name, array)
        files[folder] = name
    return files


def rows(view: View, images: Sequence[str], condition_files: dict[str, str]) -> list[dict[str, Any]]:
    """The metadata rows of a job's images (one per image)."""
    job, camera = cast(Job, view.job), camera_record(view.result)
    objects = [entry for entry in instance_record(view.result)["instances"] if entry["pixels"] > 0]
    out = []
    for index, name in enumerate(images):
        out.append(
            {
                "file_name": f"images/{name}",
                "prompt": job.prompt,
                "negative_prompt": job.negative_prompt,
                "style": job.style,
                "seed": job.seed + index,
                "camera": job.camera,
                "K": camera["K"],
                "camera_to_world": camera["camera_to_world"],
                "width": camera["width"],
                "height": camera["height"],
                "scene": Path(job.scene).name,  # type: ignore[arg-type]  # dataset jobs are of scene files
                "scene_sha256": job.scene_sha256,
                "labels": sorted({entry["label"] for entry in objects}),
                "objects": [{"index": e["index"], "id": e["id"], "label": e["label"]} for e in objects],
                "conditions": dict(job.conditions),
                **{f"{folder}_file": path for folder, path in condition_files.items()},
                "job": job.hash,
                **_carry_row(view.extra.get("carry"), index),
            }
        )
    return out


def _carry_row(carried, index):
    """The row keys of a carried image: the images it carried from, the share carried and its layer file."""
    if not carried:
        return {}
    return {
        "carried_from": [f"images/{name}" for name in carried["sources"][index]],
        "carried_fraction": carried["carried_fraction"],
        "carried_file": f"images/{carried['layers'][index]}",
    }


def save_record(out: StrPath, job: Job, job_rows: list[dict[str, Any]]) -> None:
    """Mark the job done: its rows, written after every file they name."""
    make_folder(Path(out) / RECORDS)
    atomic_write_text(job_record_path(out, job), json.dumps({"job": job.to_dict(), "rows": job_rows}) + "\n")


def finished_rows(out: StrPath, job: Job) -> list[dict[str, Any]] | None:
    """The job's rows if its outputs exist and verify (each image records the job's hash), else None."""
    path = job_record_path(out, job)
    try:
        job_rows = json.loads(path.read_text())["rows"]
        for row in job_rows:
            record = read_metadata(Path(out) / row["file_name"])
            if (record.get("job") or {}).get("sha256") != job.hash:
                return None
            for key, name in row.items():
                if key.endswith("_file") and not (Path(out) / name).is_file():
                    return None
    except (OSError, ValueError, KeyError, TypeError, AttributeError, Sq2imgError):  # missing or corrupt: redo
        return None
    return job_rows


def write_metadata(out: StrPath, new_rows: list[dict[str, Any]]) -> None:
    """Merge ``new_rows`` into ``OUT/metadata.jsonl`` by image, atomically.

    Rows of earlier runs (other job files into the same folder) are kept while their image is still
    in ``images/``; a new row replaces the one of the same ``file_name``. So the file describes every
    image the folder holds, whichever run drew it.
    """
    out = Path(out)
    merged = {row["file_name"]: row for row in read_metadata_rows(out) if (out / row["file_name"]).is_file()}
    merged.update((row["file_name"], row) for row in new_rows)
    lines = [json.dumps(merged[name], sort_keys=False) for name in sorted(merged)]
    atomic_write_text(out / "metadata.jsonl", "".join(line + "\n" for line in lines))


def read_metadata_rows(out: StrPath) -> list[dict[str, Any]]:
    """The rows of ``OUT/metadata.jsonl`` that name an image of ``images/`` (none when it is missing);
    lines that are not such rows (a hand edit) are dropped, not fatal: the file is rebuilt from them."""
    path = Path(out) / "metadata.jsonl"
    try:
        text = path.read_text(encoding="utf-8")
    except (FileNotFoundError, UnicodeDecodeError):
        return []
    except OSError as exc:
        raise Sq2imgError(f"{path}: cannot read the dataset's metadata ({exc.strerror}); fix or remove it") from None
    rows = []
    for line in text.splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue
        name = row.get("file_name") if isinstance(row, dict) else None
        folder, _, image = name.partition("/") if isinstance(name, str) else ("", "", "")
        if folder == "images" and image not in ("", ".", "..") and "/" not in image and "\0" not in image:
            rows.append(row)
    return rows


def run_jobs(
    jobs: Sequence[Job],
    renderer: Renderer,
    generator: "Generator",
    out: StrPath,
    batch_size: int = 1,
    progress: object = None,
) -> list[tuple[Job, list[dict[str, Any]] | Exception]]:
    """Run jobs into the dataset layout, up to ``batch_size`` images per diffusers call.

    Returns ``[(job, rows or the exception that stopped it)]``; each finished job's rows are also
    saved as its done record. A failing view fails its job only; a failing batched call, its jobs.
    Jobs that carry (``carry_from``) are drawn after the others, one at a time in order, each over
    what it carries from the jobs before it (drawn here, or finished in the output folder earlier).
    """
    drawn: dict[str, Any]
    views, outcomes, drawn = [], {}, {}
    for job in jobs:
        if job.carry_from:
            continue
        try:
            view = render_view(job, renderer)
            views.append((view, write_view(view, out)))
        except Exception as exc:  # noqa: BLE001 - the job's failure, reported by the caller
            outcomes[job.hash] = exc
    try:
        images_of = draw_many([view for view, _ in views], generator, batch_size, progress)
    except Exception as exc:  # noqa: BLE001 - e.g. out of memory: every job of the call fails
        images_of = [exc] * len(views)
    for (view, condition_files), images in zip(views, images_of, strict=True):
        job = cast(Job, view.job)
        try:
            if isinstance(images, Exception):
                raise images
            paths = save_images(images, job, make_folder(Path(out) / "images"))
            _finish(out, view, paths, condition_files, outcomes, drawn, images)
        except Exception as exc:  # noqa: BLE001
            outcomes[job.hash] = exc
    for job in jobs:
        if job.carry_from:
            try:
                _run_carried(job, renderer, generator, out, outcomes, drawn, progress)
            except Exception as exc:  # noqa: BLE001 - the job's failure (or its source's), reported by the caller
                outcomes[job.hash] = exc
    return [(job, outcomes[job.hash]) for job in jobs]


def _finish(out, view, paths, condition_files, outcomes, drawn, images):
    """A drawn job's rows and done record; its images kept for the jobs that carry from it."""
    job = view.job
    outcomes[job.hash] = rows(view, [path.name for path in paths], condition_files)
    save_record(out, job, outcomes[job.hash])
    drawn[job.hash] = view_source(view, images, paths)


def _run_carried(job, renderer, generator, out, outcomes, drawn, progress):
    """Render, draw over what it carries (:func:`sq2img.views.draw_carried`) and save one carrying job."""
    sources = [drawn.get(digest) or finished_source(out, digest, renderer) for digest in job.carry_from]
    view = render_view(job, renderer)
    condition_files = write_view(view, out)
    folder = make_folder(Path(out) / "images")
    images = draw_carried(view, generator, folder, sources, job.carry_strength, progress=progress)
    _finish(out, view, save_images(images, job, folder), condition_files, outcomes, drawn, images)


def finished_source(out: StrPath, job_hash: str, renderer: Renderer) -> CarrySource:
    """A job finished in ``out`` as a :class:`~sq2img.views.CarrySource`: its view rendered again, its images read.

    Raises
    ------
    Sq2imgError
        When the job has not finished there (it failed, or its files changed since).
    """
    job_rows = None
    try:
        job = Job.from_dict(json.loads((Path(out) / RECORDS / f"{job_hash}.json").read_text())["job"])
        job_rows = finished_rows(out, job) if job.hash == job_hash else None
    except (OSError, ValueError, KeyError, TypeError, Sq2imgError):
        pass  # not finished: said below
    if job_rows is None:
        raise Sq2imgError(
            f"the job carries from job {job_hash[:12]}, which has not finished (it failed, or its files changed);"
            " rerun the batch: that job runs again first"
        )
    images = []
    for row in job_rows:
        with open_image(Path(out) / row["file_name"]) as opened:
            images.append(opened.convert("RGB"))
    return view_source(render_view(job, renderer, preview=False), images, [row["file_name"] for row in job_rows])
