"""Draw docs/living_room_conditions.png: the living room's depth, normal and seg images side by side.

    python docs/make_conditions_figure.py [--gl raycast]
"""

import argparse
from pathlib import Path

from sq2img.render.conditions import condition_image
from sq2img.edit.sheet import contact_sheet
from sq2img.render import Renderer
from sq2img.scene import load_scene

ROOT = Path(__file__).resolve().parent.parent
CAPTIONS = {
    "depth": ["depth", "disparity, near bright"],
    "normal": ["normal", "NormalBae: blue front, red left, green up"],
    "seg": ["seg", "ADE20K-150 classes from the labels"],
}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gl", default=None, help="rendering backend (default: auto)")
    parser.add_argument("--camera", default="front")
    parser.add_argument("-o", "--out", default=str(ROOT / "docs" / "living_room_conditions.png"))
    args = parser.parse_args()
    scene = load_scene(ROOT / "examples" / "living_room.sq.json")
    with Renderer(args.gl) as renderer:
        result = renderer.render(scene, scene.cameras[args.camera], preview=False)
    columns = [(caption, [condition_image(result, name)]) for name, caption in CAPTIONS.items()]
    contact_sheet(columns, tile_width=384).save(args.out, optimize=True)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
