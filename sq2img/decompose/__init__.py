"""Superquadric decomposition of point clouds (SuperDec: network + Levenberg-Marquardt).

Public API
----------
decompose_object(points, normals=None, ...) -> DecompositionResult
    One object: primitives in the input frame and the point-to-primitive assignment.
decompose_objects(clouds, ...) -> list of DecompositionResult
    Many objects batched through the network and the refinement.
decompose_scene(objects, ...) -> sq2img.scene.Scene
    Objects (:class:`sq2img.decompose.inputs.ObjectCloud`) to a scene with framing cameras.
load_model(path=None, device="cpu")
    The shipped (or a given) safetensors checkpoint.

Each object is centred on its bounding-box centre and scaled into the sphere of radius 0.5 (the
frame the network was trained in); results are mapped back to the input's frame and units.

Pipeline (:mod:`.pipeline`): the network (:mod:`.model`) predicts up to 16 primitives and a soft
segmentation; Levenberg-Marquardt (:mod:`.refine`) refines them. For single objects (and scenes
of at most 8) the default also refines 4-, 6- and 8-way k-means starts in the same batch, grows
primitives on poorly fitted clusters and prunes unneeded ones (:mod:`.structure`), keeps the fit
with the best L2 Chamfer proxy and polishes it on a denser sample of the points; larger scenes
refine only each object's better start of the network's and a 6-way k-means, to stay within
seconds.
"""

from sq2img.decompose.pipeline import (
    LARGE_SCENE_OPTIONS,
    DecompositionResult,
    decompose_object,
    decompose_objects,
    decompose_scene,
    resolve_device,
)
from sq2img.decompose.weights_io import DEFAULT_WEIGHTS, load_model

__all__ = [
    "DecompositionResult",
    "LARGE_SCENE_OPTIONS",
    "decompose_object",
    "decompose_objects",
    "decompose_scene",
    "load_model",
    "resolve_device",
    "DEFAULT_WEIGHTS",
]
