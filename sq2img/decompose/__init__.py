"""Superquadric decomposition of point clouds (SuperDec: network + Levenberg-Marquardt).

Public API
----------
decompose_object(points, normals=None, ...) -> DecompositionResult
    One object: primitives in the input frame and the point-to-primitive assignment.
decompose_objects(clouds, settings=None, ...) -> list of DecompositionResult
    Many objects batched through the network and the refinement; what it does is one
    :class:`DecomposeSettings` value (presets in ``PRESETS``: "default", "large-scene").
decompose_scene(objects, ...) -> sq2img.scene.Scene
    Objects (:class:`sq2img.decompose.inputs.read.ObjectCloud`) to a scene with framing cameras.
decompose_scan(points, normals=None, up="z", shell=True, ...) -> (Scene, ScanSegmentation)
    An unlabelled room scan: floor, ceiling and walls as thin boxes (:mod:`.scenes.shell`), the other
    points clustered into objects and decomposed (:mod:`.scenes.scan`).
decompose_room(objects, up="z", ...) -> sq2img.scene.Scene
    A scene's objects (labelled points, mesh nodes): a room of 2-25 gets its labelled floor and walls
    as shell boxes and each other object fitted whole, as one part and as box parts, keeping what its
    depth shows best for its primitives; other counts as decompose_scene.
load_model(path=None, device="cpu")
    The shipped (or a given) safetensors checkpoint.

Each object is centred on its bounding-box centre and scaled into the sphere of radius 0.5 (the
frame the network was trained in); results are mapped back to the input's frame and units.

Pipeline (:mod:`.pipeline`): an object whose points lie on one box or slab within the noise
becomes that box (:mod:`.fit.boxfit`); for the others the network (:mod:`.network.model`) predicts up to 16
primitives and a soft segmentation, seeing the object with each axis turned up and keeping the
best view (``network_views``), and Levenberg-Marquardt (:mod:`.fit.refine`) refines them. For a
single object the default also refines an 8-way k-means start in the same batch, grows
primitives on poorly fitted clusters and prunes unneeded ones (:mod:`.fit.structure`), keeps the fit
with the best L2 Chamfer proxy (raised by the share of points it leaves uncovered,
:mod:`.fit.coverage`) and polishes it on a denser sample of the points; scenes of
several objects refine one 12-way k-means start per object (the ``"large-scene"`` preset), to stay within seconds.
The network gate (``DecomposeSettings.network_fallback``, off by default) first refines the
network's start alone and keeps it where its proxy is low enough, searching the others only.
k-means starts are batched in torch over all objects and cluster counts (:mod:`.fit.kmeans`); fit
quality is the L2 Chamfer proxy of :mod:`.fit.metrics`; primitives travel as a typed
:class:`PrimitiveBatch` (:mod:`.fit.primitives`).

Sub-packages
------------
:mod:`.inputs`
    Reading point clouds, meshes, labels and mesh scenes into :class:`ObjectCloud` values.
:mod:`.fit`
    Superquadric geometry in torch, typed primitive batches, k-means starts, Levenberg-Marquardt,
    growing and pruning, the one-box test, coverage and the Chamfer proxy.
:mod:`.network`
    The SuperDec network, its weights (``network/weights/``, with ``MODEL_CARD.md``), procedural
    training data, targets and training (``python -m sq2img.decompose.network.train``).
:mod:`.scenes`
    Whole scenes from scans: segmentation, the room shell, box parts and the depth check.

:mod:`.pipeline` joins them; :mod:`.settings` holds every setting; :mod:`.command` is the CLI's
``sq2img decompose``. Imports point one way: ``command`` -> ``scenes`` -> ``pipeline`` ->
``network.model``, ``fit`` (and ``fit.geometry`` at the bottom); ``inputs`` and ``settings`` use
no other part; the training tools (``network.targets``, ``network.train``) run the pipeline.
"""

import importlib

# Names are imported on first use so that ``import sq2img.decompose`` (and the CLI's parser) stays
# free of torch until a decomposition actually runs.
_EXPORTS = {
    "DecompositionResult": "sq2img.decompose.pipeline",
    "decompose_object": "sq2img.decompose.pipeline",
    "decompose_objects": "sq2img.decompose.pipeline",
    "decompose_scene": "sq2img.decompose.pipeline",
    "resolve_device": "sq2img.decompose.pipeline",
    "decompose_scan": "sq2img.decompose.scenes.scan",
    "decompose_room": "sq2img.decompose.scenes.scan",
    "segment_scan": "sq2img.decompose.scenes.scan",
    "DecomposeSettings": "sq2img.decompose.settings",
    "PRESETS": "sq2img.decompose.settings",
    "PrimitiveBatch": "sq2img.decompose.fit.primitives",
    "Fit": "sq2img.decompose.fit.primitives",
    "ObjectCloud": "sq2img.decompose.inputs.read",
    "read_objects": "sq2img.decompose.inputs.read",
    "usable_objects": "sq2img.decompose.inputs.read",
    "load_model": "sq2img.decompose.network.weights_io",
    "DEFAULT_WEIGHTS": "sq2img.decompose.network.weights_io",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'sq2img.decompose' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
