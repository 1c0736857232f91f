"""Write the derived inputs of the README's and docs' commands from ``examples/living_room.sq.json``.

* ``photo.jpg``: the room's shaded preview from its ``front`` camera at 640x480, standing in for a
  photo to restyle (``sq2img render ... --init-image examples/photo.jpg``);
* ``superdec_out.npz``: the room in the official SuperDec output format (``scale`` (B, 16, 3),
  ``rotation`` (B, 16, 3, 3), ``translation`` (B, 16, 3), ``exponents`` (B, 16, 2), ``exist``
  (B, 16, 1), ``names`` (B,)), y-up as SuperDec writes it; each object fills SuperDec's 16
  primitive slots, the unused ones with ``exist`` 0 (the books' 21 primitives make it 21 slots
  here) (``sq2img import-superdec examples/superdec_out.npz -o scene.sq.json``).

The other inputs are written by hand (``sweep.toml``, ``labels.json``, ``edits/``) or by
``point_clouds/make_point_clouds.py``. Usage: ``python examples/make_snippet_inputs.py``
(rewrites the two files).
"""

import io
from pathlib import Path

import numpy as np
from PIL import Image

from sq2img.io import atomic_write_bytes
from sq2img.render import Renderer
from sq2img.scene import load_scene

HERE = Path(__file__).resolve().parent
SCENE = HERE / "living_room.sq.json"
PHOTO_SIZE = (640, 480)  # not the camera's 512x512: `render --init-image` resizes it and says so
SUPERDEC_SLOTS = 16  # primitive queries of the SuperDec network
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # (x, y, z) -> (x, z, -y)


def photo_bytes(scene):
    """JPEG bytes of the scene's shaded preview from its ``front`` camera at :data:`PHOTO_SIZE`."""
    camera = scene.cameras["front"].with_size(*PHOTO_SIZE)
    with Renderer("auto") as renderer:
        color = renderer.render(scene, camera, preview=True, normals=False).color
    buffer = io.BytesIO()
    Image.fromarray(color).save(buffer, format="JPEG", quality=80)
    return buffer.getvalue()


def superdec_arrays(scene):
    """The scene's primitives as SuperDec's output arrays (y-up), one batch entry per object."""
    count = len(scene.objects)
    slots = max(SUPERDEC_SLOTS, *(len(obj.primitives) for obj in scene.objects))
    arrays = {
        "scale": np.full((count, slots, 3), 0.05, np.float32),
        "rotation": np.tile(np.eye(3, dtype=np.float32), (count, slots, 1, 1)),
        "translation": np.zeros((count, slots, 3), np.float32),
        "exponents": np.ones((count, slots, 2), np.float32),
        "exist": np.zeros((count, slots, 1), np.float32),
    }
    for b, obj in enumerate(scene.objects):
        for p, prim in enumerate(obj.primitives):
            arrays["scale"][b, p] = prim.scale
            arrays["exponents"][b, p] = prim.exponents
            arrays["rotation"][b, p] = Z_UP_TO_Y_UP @ prim.rotation_matrix
            arrays["translation"][b, p] = Z_UP_TO_Y_UP @ np.asarray(prim.translation)
            arrays["exist"][b, p] = 1.0
    arrays["names"] = np.array([obj.id for obj in scene.objects])
    return arrays


def main():
    scene = load_scene(SCENE)
    atomic_write_bytes(HERE / "photo.jpg", photo_bytes(scene))
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **superdec_arrays(scene))
    atomic_write_bytes(HERE / "superdec_out.npz", buffer.getvalue())
    print(f"wrote {HERE / 'photo.jpg'} and {HERE / 'superdec_out.npz'} ({len(scene.objects)} objects)")


if __name__ == "__main__":
    main()
