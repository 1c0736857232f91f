"""sq2img: controllable image generation driven by superquadric scenes.

The main names are here, imported on first use (as diffusers does), so ``import sq2img`` costs
next to nothing and imports neither torch nor diffusers until a name that needs them is used:

>>> import sq2img
>>> scene = sq2img.load_scene("examples/living_room.sq.json")
>>> result = sq2img.Renderer().render(scene, scene.cameras["front"])
>>> image = sq2img.condition_image(result, "depth")

The geometry core (:mod:`sq2img.superquadric`, :mod:`sq2img.scene`, :mod:`sq2img.camera`) needs
only numpy, scipy and trimesh; decomposition, rendering, generation, the workflows (views, batch,
edit scripts) and the front ends (CLI, app) build on it, each layer importing only those below it
(README, "Code map"; ``tests/test_layers.py`` keeps it so).
"""

import importlib

from .version import __version__

# name -> the module that defines it; nothing is imported until the name is used
_EXPORTS = {
    # core: geometry and scenes
    "superquadric": "sq2img.superquadric",
    "Primitive": "sq2img.scene",
    "SceneObject": "sq2img.scene",
    "Scene": "sq2img.scene",
    "load_scene": "sq2img.scene",
    "save_scene": "sq2img.scene",
    "Camera": "sq2img.camera",
    "Sq2imgError": "sq2img.errors",
    # decompose: point clouds and meshes -> superquadrics
    "DecomposeSettings": "sq2img.decompose",
    "decompose_object": "sq2img.decompose",
    "decompose_objects": "sq2img.decompose",
    "decompose_scene": "sq2img.decompose",
    "decompose_scan": "sq2img.decompose",
    # render: depth, instances, normals and the control images
    "Renderer": "sq2img.render",
    "RenderResult": "sq2img.render",
    "write_outputs": "sq2img.render",
    "condition_image": "sq2img.render.conditions",
    "export_scene": "sq2img.interop",
    # generation: ControlNet + Stable Diffusion
    "Generator": "sq2img.generation",
    "load_generator": "sq2img.generation",
    # workflows: views to generate, edit scripts
    "Job": "sq2img.views",
    "plan": "sq2img.views",
    "run_script": "sq2img.edit",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str) -> object:
    if name in _EXPORTS:
        module = importlib.import_module(_EXPORTS[name])
        value = module if module.__name__ == f"sq2img.{name}" else getattr(module, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'sq2img' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
