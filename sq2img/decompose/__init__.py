"""Superquadric decomposition of point clouds (SuperDec: network + Levenberg-Marquardt).

Public API
----------
decompose_object(points, normals=None, ...) -> DecompositionResult
    One object: primitives in the input frame and the point-to-primitive assignment.
decompose_objects(clouds, settings=None, ...) -> list of DecompositionResult
    Many objects batched through the network and the refinement; what it does is one
    :class:`DecomposeSettings` value (presets in ``PRESETS``: "default", "large-scene").
decompose_scene(objects, ...) -> sq2img.scene.Scene
    Objects (:class:`sq2img.decompose.inputs.ObjectCloud`) to a scene with framing cameras.
decompose_scan(points, normals=None, up="z", shell=True, ...) -> (Scene, ScanSegmentation)
    An unlabelled room scan: floor, ceiling and walls as thin boxes (:mod:`.shell`), the other
    points clustered into objects and decomposed (:mod:`.scan`).
load_model(path=None, device="cpu")
    The shipped (or a given) safetensors checkpoint.

Each object is centred on its bounding-box centre and scaled into the sphere of radius 0.5 (the
frame the network was trained in); results are mapped back to the input's frame and units.

Pipeline (:mod:`.pipeline`): an object whose points lie on one box or slab within the noise
becomes that box (:mod:`.boxfit`); for the others the network (:mod:`.model`) predicts up to 16
primitives and a soft segmentation, seeing the object with each axis turned up and keeping the
best view (``network_views``), and Levenberg-Marquardt (:mod:`.refine`) refines them. For a
single object the default also refines an 8-way k-means start in the same batch, grows
primitives on poorly fitted clusters and prunes unneeded ones (:mod:`.structure`), keeps the fit
with the best L2 Chamfer proxy (raised by the share of points it leaves uncovered,
:mod:`.coverage`) and polishes it on a denser sample of the points; scenes of
several objects refine one 12-way k-means start per object (the ``"large-scene"`` preset), to stay within seconds.
The network gate (``DecomposeSettings.network_fallback``, off by default) first refines the
network's start alone and keeps it where its proxy is low enough, searching the others only.
k-means starts are batched in torch over all objects and cluster counts (:mod:`.kmeans`); fit
quality is the L2 Chamfer proxy of :mod:`.metrics`; primitives travel as a typed
:class:`PrimitiveBatch` (:mod:`.primitives`).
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
    "decompose_scan": "sq2img.decompose.scan",
    "segment_scan": "sq2img.decompose.scan",
    "DecomposeSettings": "sq2img.decompose.settings",
    "PRESETS": "sq2img.decompose.settings",
    "PrimitiveBatch": "sq2img.decompose.primitives",
    "Fit": "sq2img.decompose.primitives",
    "load_model": "sq2img.decompose.weights_io",
    "DEFAULT_WEIGHTS": "sq2img.decompose.weights_io",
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
