"""The dataset layout of a batch run, loadable with ``datasets.load_dataset("imagefolder", data_dir=OUT)``.

::

    OUT/images/<job>_seed<n>.png              generated images (sq2img metadata in each PNG)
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
from pathlib import Path

import numpy as np

from .errors import Sq2imgError
from .io import atomic_write_text, make_folder, save_png
from .metadata import read_metadata
from .render.conditions import condition_array
from .render.outputs import camera_record, depth_millimetres, instance_record
from .views import draw_many, render_view, save_images

CONDITION_FOLDERS = ("depth16", "control", "normal", "seg", "instances")
RECORDS = ".jobs"


def dataset_folders(out):
    """The folders of the layout under ``out`` (existing or not)."""
    out = Path(out)
    return [out / "images", *(out / "conditions" / name for name in CONDITION_FOLDERS), out / RECORDS]


def job_record_path(out, job):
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


def write_view(view, out):
    """Write a rendered :class:`~sq2img.views.View`'s condition images; their names relative to ``out``."""
    files = {}
    for folder, array in _condition_arrays(view.result, view.job.encoding).items():
        name = f"conditions/{folder}/{view.job.view_name}.png"
        make_folder(Path(out) / "conditions" / folder)
        save_png(Path(out) / name, array)
        files[folder] = name
    return files


def rows(view, images, condition_files):
    """The metadata rows of a job's images (one per image)."""
    job, camera = view.job, camera_record(view.result)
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
                "scene": Path(job.scene).name,
                "scene_sha256": job.scene_sha256,
                "labels": sorted({entry["label"] for entry in objects}),
                "objects": [{"index": e["index"], "id": e["id"], "label": e["label"]} for e in objects],
                "conditions": dict(job.conditions),
                **{f"{folder}_file": path for folder, path in condition_files.items()},
                "job": job.hash,
            }
        )
    return out


def save_record(out, job, job_rows):
    """Mark the job done: its rows, written after every file they name."""
    make_folder(Path(out) / RECORDS)
    atomic_write_text(job_record_path(out, job), json.dumps({"job": job.to_dict(), "rows": job_rows}) + "\n")


def finished_rows(out, job):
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


def write_metadata(out, all_rows):
    """``OUT/metadata.jsonl`` from every finished job's rows (rewritten whole, atomically)."""
    lines = [json.dumps(row, sort_keys=False) for row in sorted(all_rows, key=lambda row: row["file_name"])]
    atomic_write_text(Path(out) / "metadata.jsonl", "".join(line + "\n" for line in lines))


def run_jobs(jobs, renderer, generator, out, batch_size=1, progress=None):
    """Run jobs into the dataset layout, up to ``batch_size`` images per diffusers call.

    Returns ``[(job, rows or the exception that stopped it)]``; each finished job's rows are also
    saved as its done record. A failing view fails its job only; a failing batched call, its jobs.
    """
    views, outcomes = [], {}
    for job in jobs:
        try:
            view = render_view(job, renderer)
            views.append((view, write_view(view, out)))
        except Exception as exc:  # noqa: BLE001 - the job's failure, reported by the caller
            outcomes[job.hash] = exc
    try:
        drawn = draw_many([view for view, _ in views], generator, batch_size, progress)
    except Exception as exc:  # noqa: BLE001 - e.g. out of memory: every job of the call fails
        drawn = [exc] * len(views)
    for (view, condition_files), images in zip(views, drawn, strict=True):
        job = view.job
        try:
            if isinstance(images, Exception):
                raise images
            paths = save_images(images, job, make_folder(Path(out) / "images"))
            outcomes[job.hash] = rows(view, [path.name for path in paths], condition_files)
            save_record(out, job, outcomes[job.hash])
        except Exception as exc:  # noqa: BLE001
            outcomes[job.hash] = exc
    return [(job, outcomes[job.hash]) for job in jobs]
