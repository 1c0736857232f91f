"""Scene edits as scripts: the ``.sqe`` language, its checker and runner, and contact sheets.

>>> from sq2img.edit import run_script
>>> for step in run_script(scene, "render original\nmove plant by 0.5 0 0\nrender moved"):
...     print(step.stem, step.caption)

The Python API for single edits is the :class:`~sq2img.scene.Scene` methods themselves
(``scene.move("plant", by=(0.5, 0, 0))`` returns a new scene).
"""

from .language import COMMANDS, Command, EditError, EditErrors, parse_script, read_script
from .script import SaveAction, Step, apply_script, check_script, run_script
from .sheet import contact_sheet

__all__ = [
    "COMMANDS",
    "Command",
    "EditError",
    "EditErrors",
    "SaveAction",
    "Step",
    "apply_script",
    "check_script",
    "contact_sheet",
    "parse_script",
    "read_script",
    "run_script",
]
