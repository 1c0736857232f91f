"""The decomposition pipeline: normalise, start (network, k-means), refine (LM, growing, pruning), choose.

The public functions are re-exported by :mod:`sq2img.decompose`; see its docstring for the API.
"""

import hashlib
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike

from sq2img import devices, superquadric
from sq2img.camera import auto_camera, orbit_cameras
from sq2img.decompose.fit.boxfit import BOX_EXPONENT, one_box_fits, principal_boxes
from sq2img.decompose.fit.coverage import coverage_tolerance, uncovered_share
from sq2img.decompose.fit.geometry import axis_aligned_rotations
from sq2img.decompose.fit.kmeans import kmeans_starts
from sq2img.decompose.fit.metrics import chamfer_proxy
from sq2img.decompose.fit.primitives import Fit, PrimitiveBatch
from sq2img.decompose.fit.refine import levenberg_marquardt, radial_assignment
from sq2img.decompose.fit.structure import grow, prune
from sq2img.decompose.inputs.read import ObjectCloud
from sq2img.decompose.network.model import SuperDec
from sq2img.decompose.network.weights_io import DEFAULT_WEIGHTS, load_model
from sq2img.decompose.settings import PRESETS, DecomposeSettings, resolve_settings
from sq2img.errors import Sq2imgError
from sq2img.scene import Primitive, Scene, SceneObject

# One object for decompose_objects: its (N, 3) points, or (points, normals).
Cloud = ArrayLike | tuple[ArrayLike, ArrayLike | None]

# How to run (not what to do: that is DecomposeSettings): the keyword arguments of decompose_objects
# that decompose_scene and decompose_scan pass through.
RUNTIME_OPTIONS = ("model", "weights", "device", "progress")
_MODEL_CACHE: dict[tuple[str, str], SuperDec] = {}
# Shape exponent of k-means starts on the object's box axes (kmeans_frame="object"): furniture
# parts are mostly boxes.
_OBJECT_FRAME_EXPONENT = 0.2


@dataclass
class DecompositionResult:
    """Superquadrics fitted to one object.

    Attributes
    ----------
    primitives : list of sq2img.scene.Primitive
        In the input's frame and units.
    assignment : (N,) int ndarray
        Index into ``primitives`` of the primitive nearest (radially) to each input point,
        computed on first use (a scene does not need it: it was 5 % of a 50-object decomposition).
    points : (N, 3) ndarray
        The object's finite input points (input frame).
    existence : (K,) float ndarray
        Network existence probability of each primitive (1 for the k-means baseline).
    chamfer : float
        Two-sided L2 Chamfer proxy (mean squared distances) in the normalised frame (radius 0.5)
        after refinement.
    centre : (3,) ndarray
        Normalisation centre (input units).
    factor : float
        Normalisation scale (normalised = (x - centre) * factor).
    fallback : bool or None
        With the network gate (``DecomposeSettings.network_fallback``): False where the network's
        refined fit was kept, True where its proxy was too high and every start was searched;
        None without the gate.
    """

    primitives: list[Primitive]
    points: np.ndarray = field(repr=False)
    existence: np.ndarray
    chamfer: float
    centre: np.ndarray
    factor: float
    fallback: bool | None = None

    @cached_property
    def assignment(self) -> np.ndarray:
        return _assign_points(self.points, self.primitives)


class _StageBar:
    """A tqdm bar over the pipeline's stages, on stderr, naming the stage running; silent unless ``enabled``.

    ``enabled`` may be the bar's description (str: what the caller will write), else it counts the fits.
    """

    def __init__(self, stages: Iterable[str], objects: int, enabled: bool | str) -> None:
        from tqdm import tqdm

        self.stages, self.done = list(stages), 0
        noun = "object" if objects == 1 else "objects"
        self.bar = tqdm(
            total=len(self.stages),
            desc=enabled if isinstance(enabled, str) else f"decomposing {objects} {noun}",
            unit="stage",
            file=sys.stderr,
            disable=not enabled,
        )
        self.bar.set_postfix_str(self.stages[0])

    def next(self) -> None:
        """Mark the running stage done and show the next one."""
        self.done += 1
        self.bar.update(1)
        if self.done < len(self.stages):
            self.bar.set_postfix_str(self.stages[self.done])
        else:
            self.bar.close()


def resolve_device(device: str | torch.device | None = "auto") -> torch.device:
    """The ``torch.device`` for ``device`` (see :func:`sq2img.devices.resolve_device`).

    ``"auto"`` (or ``None``) is cuda when available, else cpu: the decomposer is not tested on
    Apple MPS, so it is used only when asked for.
    """
    if device in (None, "auto"):
        device = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(devices.resolve_device(str(device)))


def cached_model(weights: str | Path | None, device: torch.device | str) -> SuperDec:
    """The network of ``weights`` (default the shipped ones) on ``device``, loaded once per process."""
    key = (str(weights or DEFAULT_WEIGHTS), str(device))
    if key not in _MODEL_CACHE:
        _MODEL_CACHE[key] = load_model(weights, device)
    return _MODEL_CACHE[key]


def _normalisation(points):
    """Centre (3,) and factor of the map ``(x - centre) * factor`` into the sphere of radius 0.5."""
    centre = 0.5 * (points.min(0) + points.max(0))
    radius = float(np.sqrt(((points - centre) ** 2).sum(1)).max())
    # A cloud of identical points still gets a finite frame: a radius at float64 resolution.
    floor = 1e-9 * max(1.0, float(np.abs(centre).max()))
    return centre, 0.5 / max(radius, floor)


def object_seed(points: np.ndarray) -> int:
    """A seed (32 bits) of an object's points (N, 3): a hash of their float64 bytes."""
    digest = hashlib.blake2b(np.ascontiguousarray(points, dtype=np.float64).tobytes(), digest_size=4).digest()
    return int.from_bytes(digest, "little")


def _generators(originals, settings):
    """The subsampling generator of every object: one shared, or with ``settings.independent_objects``
    one per object seeded by ``settings.seed`` and its points (:func:`object_seed`); and the objects'
    seeds for k-means (None when shared)."""
    if not settings.independent_objects:
        return [np.random.default_rng(settings.seed)] * len(originals), None
    seeds = [object_seed(points) for points in originals]
    return [np.random.default_rng([settings.seed, s]) for s in seeds], torch.as_tensor(seeds, dtype=torch.long)


def _normalised_batch(clouds, frames, count, rngs):
    """(B, count, 3) float32 tensor: each cloud subsampled (or repeated, by its generator of ``rngs``)
    and mapped by its frame."""
    batch = []
    for points, (centre, factor), rng in zip(clouds, frames, rngs, strict=True):
        pick = rng.choice(len(points), size=count, replace=len(points) < count)
        batch.append(((points[pick] - centre) * factor).astype(np.float32))
    return torch.as_tensor(np.stack(batch))


def _select(primitives, max_primitives, min_share=0.004):
    """Active network primitives (B, P) bool: existence > 0.5 and some points claimed, capped by mass."""
    mass = primitives.assignment.mean(1)
    exist = primitives.existence
    active = (exist > 0.5) & (mass > min_share)
    score = torch.where(active, mass, torch.full_like(mass, -1.0))
    if max_primitives is not None and max_primitives < score.shape[1]:
        top = score.topk(max_primitives, dim=1).indices
        capped = torch.zeros_like(active).scatter_(1, top, True)
        active = active & capped
    empty = active.sum(1) == 0
    if empty.any():
        best = (exist * mass).argmax(1)
        active[empty, best[empty]] = True
    return active


def _network_predictions(model, batch, device, chunk=32):
    """The network's primitives (every query active) for a batch of normalised clouds, on the CPU."""
    outs = []
    with torch.no_grad():
        for start in range(0, batch.shape[0], chunk):
            outs.append(model(batch[start : start + chunk].to(device)))
    return PrimitiveBatch.from_prediction({k: torch.cat([o[k] for o in outs]).cpu() for k in outs[0]})


def _to_primitives(scale, exponents, rotation, translation, active, centre, factor):
    prims = []
    for j in np.flatnonzero(active):
        prims.append(
            Primitive.from_arrays(
                np.maximum(scale[j] / factor, 1e-9),
                np.clip(exponents[j], 0.1, 1.9),
                rotation[j],
                translation[j] / factor + centre,
            )
        )
    return prims


def _assign_points(points, prims):
    """Index of the radially nearest primitive for every input point, (N,) int."""
    if len(prims) == 1:
        return np.zeros(len(points), dtype=int)
    best = np.full(len(points), np.inf)
    index = np.zeros(len(points), dtype=int)
    for j, prim in enumerate(prims):
        local = (points - np.asarray(prim.translation)) @ prim.rotation_matrix
        d = superquadric.radial_distance(local, prim.scale, prim.exponents)
        d = np.where(np.isfinite(d), d, np.inf)
        closer = d < best
        best[closer], index[closer] = d[closer], j
    return index


def _kmeans_clusters(strategy, kmeans_k):
    """Clusters of a k-means (or box) start: "kmeans" -> kmeans_k, "kmeans5" -> 5, "box" -> 1."""
    return 1 if strategy == "box" else int(strategy[6:] or kmeans_k)


def _network_start(strategy, batch, model, device, cap, views):
    """The network's start (compacted) for a batch of objects, seen in ``views`` orientations.

    With ``views`` > 1 the network sees every object turned into each axis-aligned orientation
    (:func:`~sq2img.decompose.fit.geometry.axis_aligned_rotations`, one batch), and each object keeps
    the orientation whose prediction, turned back, has the lowest L2 Chamfer proxy: the network
    was trained on upright objects, and meshes often come y-up or lying on a side.
    """
    turns = axis_aligned_rotations(views, batch.dtype)
    v, b = len(turns), batch.shape[0]
    seen = torch.einsum("vij,bnj->vbni", turns, batch).reshape(v * b, *batch.shape[1:])
    start = _network_predictions(model, seen, device)
    if strategy == "network":
        start = start.compact(_select(start, cap))
    else:
        # Every query as a candidate (pruning removes the unneeded ones); points go to the
        # radially nearest primitive instead of the network's assignment.
        label = radial_assignment(seen, start)
        start = start.replace(assignment=torch.nn.functional.one_hot(label, start.width).to(batch.dtype)).compact()
    start = start.rotated(turns.transpose(1, 2).repeat_interleave(b, 0))
    if v == 1:
        return start
    proxy = chamfer_proxy(batch.repeat(v, 1, 1).double(), start.to(dtype=torch.float64)).reshape(v, b)
    return start.select(proxy.argmin(0) * b + torch.arange(b)).compact()


def _initial(strategy, batch, model, weights, device, cap, kmeans, views=1):
    """Initial primitives (compacted) of one start (a validated name) for a batch of objects.

    ``kmeans`` maps the k-means (and box) start names to their batched starts; ``views`` is the
    network's orientations (:func:`_network_start`).
    """
    if strategy in ("network", "network-all"):
        return _network_start(strategy, batch, model or cached_model(weights, device), device, cap, views)
    start = kmeans[strategy]  # "box" is a single principal box (growing adds the rest)
    active = start.active.clone()
    if cap is not None:
        active[:, cap:] = False
    return start.compact(active)


def _starts(strategies, batch, model, weights, device, cap, settings, object_seeds=None):
    """Every start of every object, stacked start by start: a PrimitiveBatch (len(strategies) * B, P);
    ``object_seeds`` (B,) seed each object's k-means apart (:func:`kmeans_starts`)."""
    clustered = [s for s in strategies if s not in ("network", "network-all")]
    ks = [_kmeans_clusters(s, settings.kmeans_k) for s in clustered]
    kmeans = {}
    if clustered:
        frames = None
        if settings.kmeans_frame == "object":  # every cluster on the object's own box axes, box-like
            frames = torch.as_tensor(principal_boxes(batch.double().numpy())[0])
        exponent = _OBJECT_FRAME_EXPONENT if frames is not None else 0.5
        restarts = settings.kmeans_restarts
        found = kmeans_starts(batch, ks, settings.seed, frames, exponent, restarts, object_seeds)
        kmeans = dict(zip(clustered, found, strict=True))
    views = settings.network_views
    return PrimitiveBatch.cat([_initial(s, batch, model, weights, device, cap, kmeans, views) for s in strategies])


def _lm_device(device):
    return device if device.type == "cuda" else torch.device("cpu")


def _refined(points, start, device, settings, stages):
    """LM, then growing and pruning as ``settings`` ask: a :class:`Fit` on the CPU."""
    lm_device = _lm_device(device)
    points = points.to(lm_device)
    fit = levenberg_marquardt(
        points,
        start.to(lm_device),
        iterations=settings.iterations,
        dtype=torch.float32,
        tolerance=settings.lm_tolerance,
    )
    stages.next()
    if settings.grow_threshold is not None:
        limit = min(settings.grow_limit, settings.max_primitives or settings.grow_limit)
        fit = grow(
            points,
            fit.primitives,
            max_primitives=limit,
            threshold=settings.grow_threshold,
            iterations=settings.prune_iterations + 2,
            rounds=settings.grow_rounds,
            dtype=torch.float32,
            lm_tolerance=settings.lm_tolerance,
            independent=settings.independent_objects,
        )
        stages.next()
    if settings.prune_tolerance is not None:
        fit = prune(
            points,
            fit.primitives,
            max_primitives=settings.max_primitives,
            tolerance=settings.prune_tolerance,
            iterations=settings.prune_iterations,
            dtype=torch.float32,
            lm_tolerance=settings.lm_tolerance,
            independent=settings.independent_objects,
        )
        stages.next()
    return Fit(fit.primitives.to("cpu"), fit.chamfer.cpu())


def _unrefined(points, start):
    """The start as it is, scored by the proxy (computed in float64)."""
    return Fit(start, chamfer_proxy(points.double(), start.to(dtype=torch.float64)).float())


def _best_rows(chamfer, active, count, uncovered=0.0, coverage_weight=0.0, per_primitive=0.01):
    """Row (B,) of each object's best start: lowest proxy, raised by ``per_primitive`` (relative) per
    primitive and by ``coverage_weight`` times the ``uncovered`` share (B,) of its points."""
    b = active.shape[0] // count
    score = (chamfer * (1 + per_primitive * active.sum(1) + coverage_weight * uncovered)).reshape(count, b)
    score = torch.nan_to_num(score, nan=float("inf"))
    return score.argmin(0) * b + torch.arange(b)


def _gaps(points, fit, tolerance, count, settings):
    """:func:`_best_rows`' coverage arguments for ``count`` stacked starts (none for a single start)."""
    if count == 1 or not settings.coverage_weight:
        return {}
    uncovered = uncovered_share(points, fit.primitives, tolerance.repeat(count))
    return {"uncovered": uncovered, "coverage_weight": settings.coverage_weight}


def _best_fit(fit, count, **coverage):
    """Per object, the fit of the start chosen by :func:`_best_rows` (``count`` starts stacked)."""
    pick = _best_rows(fit.chamfer, fit.primitives.active, count, **coverage)
    return Fit(fit.primitives.select(pick), fit.chamfer[pick])


def _box_result(box, normalised, points, frame):
    """DecompositionResult of an object that is one box (``box`` from :func:`one_box_fits`)."""
    centre, factor = frame
    scale, rotation, translation = (torch.as_tensor(np.asarray(a))[None, None] for a in box)
    exponents = torch.full((1, 1, 2), BOX_EXPONENT, dtype=torch.float64)
    one = torch.ones(1, 1, dtype=torch.bool)
    batch = PrimitiveBatch(scale, exponents, rotation, translation, one, one.double())
    proxy = chamfer_proxy(normalised[None].double(), batch)
    exps = np.full((1, 2), BOX_EXPONENT)
    prims = _to_primitives(box[0][None], exps, box[1][None], box[2][None], [True], centre, factor)
    return DecompositionResult(prims, points, np.ones(1), float(proxy[0]), centre, float(factor))


def _clouds(clouds):
    """Finite (N, 3) float64 points of every cloud and its normalisation frame."""
    originals, frames = [], []
    for cloud in clouds:
        points = cloud[0] if isinstance(cloud, tuple) else cloud
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        points = points[np.isfinite(points).all(1)]
        if len(points) == 0:
            raise Sq2imgError("decompose: an object has no finite points: remove it or fix its coordinates")
        originals.append(points)
        frames.append(_normalisation(points))
    return originals, frames


def decompose_objects(
    clouds: Iterable[Cloud],
    settings: DecomposeSettings | None = None,
    *,
    model: SuperDec | None = None,
    weights: str | Path | None = None,
    device: str | torch.device | None = "auto",
    progress: bool = False,
    **overrides: Any,
) -> list[DecompositionResult]:
    """Decompose many objects at once (batched network and batched LM).

    Parameters
    ----------
    clouds : sequence of (points, normals) or of (N, 3) arrays
        Points in any units; normals are accepted for API symmetry (the network does not use
        them at inference).
    settings : DecomposeSettings, optional
        What to do (:class:`sq2img.decompose.settings.DecomposeSettings`); the ``"default"``
        preset when omitted.
    model : SuperDec, optional
        A loaded network; the shipped weights (or ``weights``) are used when omitted.
    weights : str or Path, optional
        Safetensors checkpoint to load when ``model`` is omitted.
    device : str
        ``"auto"``, ``"cpu"`` or ``"cuda"``.
    progress : bool or str
        Show a progress bar of the stages on stderr (a str: its description).
    **overrides
        :class:`DecomposeSettings` fields to change (``refine=False``, ``max_primitives=4``...).

    Returns
    -------
    list of DecompositionResult
    """
    settings = resolve_settings(settings, overrides)
    runtime: dict[str, Any] = dict(model=model, weights=weights, device=device, progress=progress)
    if settings.network_fallback is not None and len(settings.init) > 1 and "network" in settings.init:
        return _network_first(clouds, settings, runtime)
    device = resolve_device(device)
    originals, frames = _clouds(clouds)
    if not originals:
        return []
    rngs, object_seeds = _generators(originals, settings)
    batch = _normalised_batch(originals, frames, settings.points_per_object, rngs)
    # The one-box hypothesis first; the search below runs on the other objects only.
    tolerance = coverage_tolerance(batch)
    boxes = one_box_fits(batch, tolerance) if settings.one_box else [None] * len(originals)
    if any(box is not None for box in boxes):
        searched = [b for b, box in enumerate(boxes) if box is None]
        rest = decompose_objects([originals[b] for b in searched], settings.replace(one_box=False), **runtime)
        found = dict(zip(searched, rest, strict=True))
        return [
            found[b] if box is None else _box_result(box, batch[b], originals[b], frames[b])
            for b, box in enumerate(boxes)
        ]
    strategies, refine = settings.init, settings.refine
    # With pruning, the cap is applied after refinement so LM starts from every candidate.
    pruning = refine and settings.prune_tolerance is not None
    growing = settings.grow_threshold is not None
    cap = None if pruning else settings.max_primitives
    compared = 1 if settings.select == "before" else len(strategies)
    polishing = bool(
        refine and settings.polish_iterations and (compared > 1 or growing or settings.prune_tolerance is not None)
    )
    names = ["starts"] + (["LM"] + ["growing"] * growing if refine else [])
    names += ["pruning"] * pruning + ["polish"] * polishing
    stages = _StageBar(names, len(originals), progress)
    starts = _starts(strategies, batch, model, weights, device, cap, settings, object_seeds)
    if settings.select == "before" and len(strategies) > 1:
        # Keep each object's best start by the proxy of the unrefined primitives; refine only that.
        stacked = batch.repeat(len(strategies), 1, 1)
        scored = _unrefined(stacked, starts)
        coverage = _gaps(stacked, scored, tolerance, len(strategies), settings)
        starts = starts.select(_best_rows(scored.chamfer, starts.active, len(strategies), **coverage)).compact()
        strategies = ("best start",)
    stages.next()
    points = batch.repeat(len(strategies), 1, 1)
    fit = _refined(points, starts, device, settings, stages) if refine else _unrefined(points, starts)
    fit = _best_fit(fit, len(strategies), **_gaps(points, fit, tolerance, len(strategies), settings))
    if polishing:
        # A last LM pass on each object's chosen fit only (growing and pruning end with short ones).
        dense = batch
        if settings.polish_points is not None and settings.polish_points != settings.points_per_object:
            dense = _normalised_batch(originals, frames, settings.polish_points, rngs)
        lm_device = _lm_device(device)
        fit = levenberg_marquardt(
            dense.to(lm_device),
            fit.primitives.replace(assignment=None).to(lm_device),
            iterations=settings.polish_iterations,
            dtype=torch.float32,
            tolerance=settings.lm_tolerance,
        )
        fit = Fit(fit.primitives.to("cpu"), fit.chamfer.cpu())
        stages.next()
    return _results(originals, frames, fit)


def _network_first(clouds, settings, runtime):
    """The network gate: the network's start refined alone, kept where its proxy is at most
    ``settings.network_fallback``; every start of ``settings.init`` (the fallback) elsewhere."""
    clouds = list(clouds)
    alone = settings.replace(
        init=("network",),
        iterations=settings.network_fallback_iterations,
        refine=settings.refine and settings.network_fallback_iterations > 0,
        grow_threshold=None,
        prune_tolerance=None,
        polish_iterations=0,
        network_fallback=None,
    )
    results = [replace(r, fallback=False) for r in decompose_objects(clouds, alone, **runtime)]
    poor = [k for k, r in enumerate(results) if not r.chamfer <= settings.network_fallback]
    if poor:
        fallback = decompose_objects([clouds[k] for k in poor], settings.replace(network_fallback=None), **runtime)
        for k, result in zip(poor, fallback, strict=True):
            results[k] = replace(result, fallback=True)
    return results


def _results(originals, frames, fit):
    """One :class:`DecompositionResult` per object, in the input's frame."""
    batch = fit.primitives
    arrays = [p.numpy().astype(np.float64) for p in batch.params]
    results = []
    for b, (points, (centre, factor)) in enumerate(zip(originals, frames, strict=True)):
        act = batch.active[b].numpy()
        prims = _to_primitives(*(a[b] for a in arrays), act, centre, factor)
        results.append(
            DecompositionResult(
                primitives=prims,
                points=points,
                existence=batch.existence[b].numpy()[act].astype(np.float64),
                chamfer=float(fit.chamfer[b]),
                centre=centre,
                factor=float(factor),
            )
        )
    return results


def decompose_object(points: ArrayLike, normals: ArrayLike | None = None, **options: Any) -> DecompositionResult:
    """Decompose one object into superquadrics.

    Parameters
    ----------
    points : (N, 3) array_like
        The object's points (any units, any placement).
    normals : (N, 3) array_like, optional
        Accepted for API symmetry; unused at inference.
    **options
        As for :func:`decompose_objects` (``settings``, ``device``, ``model``, ``weights`` and
        :class:`DecomposeSettings` fields such as ``refine`` or ``max_primitives``).

    Returns
    -------
    DecompositionResult
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise Sq2imgError(
            f"decompose_object: expected an (N, 3) array of points, got shape {points.shape}: pass x, y, z rows"
        )
    return decompose_objects([(points, normals)], **options)[0]


def decompose_scene(
    objects: Iterable[ObjectCloud],
    up: str = "z",
    camera_count: int = 4,
    settings: DecomposeSettings | None = None,
    **options: Any,
) -> Scene:
    """Decompose a list of objects into a scene with framing cameras.

    Parameters
    ----------
    objects : sequence of sq2img.decompose.inputs.read.ObjectCloud
    up : {"z", "y"}
        Up axis of the data (used for the cameras).
    camera_count : int
        Orbit cameras added besides ``"auto"``.
    settings : DecomposeSettings, optional
        Default: the preset for the number of objects (:func:`sq2img.decompose.settings.preset_for`):
        ``"default"`` for one object, else ``"large-scene"`` (LM from one 12-way k-means start per
        object on 1024 points; no growing, pruning or polish). An object whose input tells its parts
        apart (``ObjectCloud.parts``: the separate surfaces of a mesh node) is fitted part by part
        with the ``"part"`` preset instead (with ``settings``' ``refine`` and ``max_primitives``, per
        part), its primitives the union of its parts'.
    **options
        As for :func:`decompose_objects` (``device``, ``model``, ``weights``, ``progress``) and
        :class:`DecomposeSettings` fields, applied over ``settings``.

    Returns
    -------
    sq2img.scene.Scene
        One SceneObject per input object that kept at least one primitive.
    """
    objects = list(objects)
    runtime, overrides = runtime_options(options)
    whole = resolve_settings(settings, overrides, len(objects))
    part = PRESETS["part"].replace(refine=whole.refine, max_primitives=whole.max_primitives, **overrides)
    primitives = fit_objects(objects, whole, part, **runtime)
    scene_objects = tuple(SceneObject(o.id, o.label, tuple(p)) for o, p in zip(objects, primitives, strict=True) if p)
    return framed(Scene(objects=scene_objects, up=up), camera_count)


def runtime_options(options: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``options`` split into the runtime ones (:data:`RUNTIME_OPTIONS`: how to run, for
    :func:`decompose_objects`) and the rest (:class:`DecomposeSettings` field overrides)."""
    runtime = {k: v for k, v in options.items() if k in RUNTIME_OPTIONS}
    return runtime, {k: v for k, v in options.items() if k not in RUNTIME_OPTIONS}


def fit_objects(
    objects: Sequence[ObjectCloud], whole: DecomposeSettings, part: DecomposeSettings, **runtime: Any
) -> list[list[Primitive]]:
    """The primitives of each object, fitted whole or part by part.

    Parameters
    ----------
    objects : sequence of sq2img.decompose.inputs.read.ObjectCloud
    whole : DecomposeSettings
        For objects fitted whole.
    part : DecomposeSettings
        For each part of an object whose input tells its parts apart (``ObjectCloud.parts``: the
        separate surfaces of a mesh node, or box parts of a scan's cluster); its primitives are the
        union of its parts'.
    **runtime
        :data:`RUNTIME_OPTIONS` of :func:`decompose_objects` (``model``, ``weights``, ``device``,
        ``progress``).

    Returns
    -------
    list of list of sq2img.scene.Primitive
        One list per object, in order (empty where nothing was kept).
    """
    primitives: list[list[Primitive]] = [[] for _ in objects]
    parts = [getattr(o, "parts", None) for o in objects]
    wholes = [k for k, p in enumerate(parts) if p is None]
    pieces = [(k, v) for k, p in enumerate(parts) if p is not None for v in np.unique(p)]
    if wholes:
        clouds = [(objects[k].points, objects[k].normals) for k in wholes]
        shown = {**runtime, "progress": _progress_label(runtime, [objects[k] for k in wholes], "")}
        for k, result in zip(wholes, decompose_objects(clouds, whole, **shown), strict=True):
            primitives[k] = list(result.primitives)
    if pieces:
        clouds = [objects[k].points[parts[k] == v] for k, v in pieces]
        parted = [objects[k] for k in dict.fromkeys(k for k, _ in pieces)]
        shown = {**runtime, "progress": _progress_label(runtime, parted, f", part by part ({len(pieces)} parts)")}
        for (k, _), result in zip(pieces, decompose_objects(clouds, part, **shown), strict=True):
            primitives[k] += result.primitives
    return primitives


def _progress_label(runtime: dict[str, Any], objects: Sequence[ObjectCloud], how: str) -> str | bool:
    """The stage bar's description: the objects the scene gets (count and first labels), or no bar."""
    if not runtime.get("progress"):
        return False
    labels = list(dict.fromkeys(str(getattr(o, "label", None) or getattr(o, "id", "")) for o in objects))
    named = ", ".join(labels[:3]) + (", ..." if len(labels) > 3 else "")
    noun = "object" if len(objects) == 1 else "objects"
    return f"decomposing {len(objects)} {noun} ({named}){how}"


def framed(scene: Scene, camera_count: int = 4) -> Scene:
    """``scene`` with an ``"auto"`` camera and ``camera_count`` orbit cameras framing all its objects."""
    if not scene.objects:
        return scene
    bounds = scene.bounds()
    cameras = {"auto": auto_camera(bounds, scene.up)}
    for k, cam in enumerate(orbit_cameras(bounds, scene.up, count=camera_count)):
        cameras[f"orbit_{k}"] = cam
    return scene.replace(cameras=cameras)
