"""Checking and running edit scripts: commands replayed on an immutable :class:`~sq2img.scene.Scene`.

:func:`check_script` replays the whole script before anything is rendered, so every selection,
camera, style and new id is resolved against the scene as it is at that line; a typo at line 30
fails at once, with its line and column, together with every other problem of the script (up to
:data:`~sq2img.edit.language.MAX_ERRORS`, as a compiler reports them). :func:`run_script` then
yields one :class:`Step` per ``render`` command (and writes ``save`` files in order).
"""

import dataclasses
import os
import warnings
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

import numpy as np

from .. import contact
from ..errors import Sq2imgError, Sq2imgWarning
from ..interop import gltf_from_scene
from ..io import StrPath, inside, read_text
from ..limits import MAX_PRIMITIVES
from ..rotation import axis_angle_quaternion, matrix_to_quaternion
from ..scene import AXES, Primitive, Scene, SceneObject, SelectionError, load_scene, save_scene, scene_to_dict
from ..styles import Style, get_style, load_styles
from ..text import terminal_safe
from ..validate import MAX_NAME_LENGTH, check_scene_document
from . import language
from .language import EditError


@dataclass(frozen=True)
class Step:
    """The scene and generation settings at one ``render`` command.

    Attributes
    ----------
    index : int
        1-based position among the script's renders.
    name : str
        The render's name (``render moved`` -> ``"moved"``).
    scene : Scene
        The scene after every edit so far.
    camera : str or None
        Camera chosen by the last ``camera`` command; None leaves the choice to the caller.
    prompt, negative : str or None
        Prompt and negative prompt (the script's, else the caller's or the scene's).
    style : str or None
        A preset name when ``style_preset``, else free text added to the prompt.
    style_preset : bool
    seed : int
        The same for every step unless the script sets another.
    lock : bool
        Whether ``lock on`` is in effect (for region-locked regeneration).
    commands_since_previous : tuple of Command
        Commands after the previous render, up to this one.
    line : int
        Line of the ``render`` command.
    carry : bool
        Whether ``carry on`` is in effect: a step that only moved objects keeps their pixels
        (:mod:`sq2img.edit.carry`) and region-locks the rest.
    """

    index: int
    name: str
    scene: Scene
    camera: str | None
    prompt: str | None
    negative: str | None
    style: str | None
    style_preset: bool
    seed: int
    lock: bool
    commands_since_previous: tuple
    line: int
    carry: bool = False

    @property
    def stem(self) -> str:
        """File-name stem ``NN_<name>``."""
        return f"{self.index:02d}_{self.name}"

    @property
    def caption(self) -> list[str]:
        """Lines describing the step: its name, then the commands since the previous render."""
        return [self.name] + [command.text for command in self.commands_since_previous]

    def free_text_prompt(self) -> str | None:
        """The prompt with a free-text style appended (a preset style is left to the generator)."""
        prompt = self.prompt or ""
        if self.style is None or self.style_preset:
            return prompt
        return f"{prompt}, {self.style}" if prompt else self.style

    def styled_prompts(self, styles: dict[str, Style] | None = None) -> tuple[str | None, str]:
        """The ``(prompt, negative)`` pair with the style applied.

        Parameters
        ----------
        styles : dict of str to sq2img.styles.Style, optional
            Presets by name; default those of :func:`sq2img.styles.load_styles`.
        """
        prompt, negative = self.free_text_prompt(), self.negative or ""
        if self.style is None or not self.style_preset:
            return prompt, negative
        preset = styles[self.style] if styles is not None and self.style in styles else get_style(self.style)
        return preset.apply(prompt, negative)


@dataclass(frozen=True)
class SaveAction:
    """A ``save`` command: write ``scene`` to ``path`` (relative to the output folder)."""

    path: Path
    scene: Scene
    command: object


def _is_inside(path_text):
    """Whether a save path names a file inside the output folder (relative, no ``..``)."""
    for flavour in (PurePosixPath, PureWindowsPath):
        path = flavour(path_text)
        if path.is_absolute() or path.drive or ".." in path.parts:
            return False
    return True


class _Skipped(Exception):
    """A command that names an object whose ``add`` failed: its error is that ``add``'s, not another."""


def _intended_id(line):
    """The id a line that failed to parse meant to add (``add ID ...``, ``add F.sq.json#ID [as ID]``), or None."""
    words = language.strip_comment(line).split()
    if len(words) < 2 or words[0] != "add":
        return None
    if "as" in words[2:-1]:
        return words[words.index("as", 2) + 1]
    return words[1].rpartition("#")[2].strip('"') or None


@dataclass(frozen=True)
class _Start:
    """What a replay starts from besides the scene: the render settings the script's commands
    change (``camera`` ... ``lock``), and what it may do (save, where, carry, physics checks)."""

    camera: str | None = None
    prompt: str | None = None
    negative: str | None = None
    seed: int | None = None
    style: str | None = None
    can_save: bool = True
    lock: bool = False
    folder: StrPath | None = None  # None: the script file's folder (or ".")
    carry: bool = False
    physics: contact.ContactOptions | None = None


class _Checker:
    """Replays commands, keeping the evolving scene and settings, and locates every problem."""

    def __init__(self, scene: Scene, source: str, cameras: Iterable[str] | None, styles: Any, start: _Start) -> None:
        self.scene, self.source, self.folder = scene, source, Path(start.folder or ".")
        self.failed_ids: set[str | None] = set()
        self.imported: dict[Any, Any] = {}
        self.cameras = list(scene.cameras) if cameras is None else list(cameras)
        self.styles = styles
        self.camera, self.prompt, self.negative = start.camera, start.prompt, start.negative
        self.seed, self.style, self.style_preset = start.seed, start.style, start.style is not None
        self.lock, self.carry = bool(start.lock), bool(start.carry)
        self.can_save = start.can_save
        self.deleted: dict[str, int] = {}
        self.render_lines: dict[Any, Any] = {}
        self.saved: dict[Any, Any] = {}
        self.pending: list[Any] = []
        self.items: list[Any] = []
        self.physics, self.contact = start.physics, start.physics or contact.ContactOptions()
        self.physics_problems: list[Any] = []
        self.changed: dict[Any, Any] = {}
        self.checked: Scene = scene
        self.known_problems: Any = None

    def error(self, line, column, message):
        return EditError(self.source, line, column, message)

    # -- selections ----------------------------------------------------------------------------
    def select(self, selection):
        for part in selection.parts:
            try:
                self.scene.select(part.text)
            except SelectionError as exc:
                if part.text in self.failed_ids:
                    raise _Skipped from None
                message = str(exc)
                if part.text in self.deleted and part.text not in self.scene.ids:
                    message = f"object {part.text!r} was deleted at line {self.deleted[part.text]}"
                raise self.error(part.line, part.column, message) from None
        return self.scene.select(selection.text)

    def new_id(self, command):
        if command.new_id in self.scene.ids:
            raise self.error(
                command.line,
                command.argument_column,
                f"an object with id {command.new_id!r} already exists; choose another id",
            )

    def check_objects(self, command, before):
        """Refuse objects that an edit made invalid (e.g. a semi-axis scaled to infinity).

        Only objects the edit replaced are validated, so long scripts stay cheap to check.
        """
        unchanged = {id(obj) for obj in before.objects}
        for obj in self.scene.objects:
            if id(obj) in unchanged:
                continue
            problems = check_scene_document(scene_to_dict(Scene(objects=(obj,))))
            if problems:
                problem = problems[0].removeprefix("objects[0].")
                raise self.error(command.line, command.column, f"this edit makes object {obj.id!r} invalid: {problem}")
        count = sum(len(obj.primitives) for obj in self.scene.objects)
        if count > MAX_PRIMITIVES:
            message = f"this edit makes {count} primitives, more than the {MAX_PRIMITIVES} sq2img renders"
            raise self.error(command.line, command.column, message)

    def note_changes(self, command, before):
        """Remember ``command`` as the last edit of the objects it changed (to locate physics problems)."""
        unchanged = {id(obj) for obj in before.objects}
        self.changed.update((obj.id, command) for obj in self.scene.objects if id(obj) not in unchanged)

    def check_physics(self, command):
        """At a ``render`` or ``save``: note the interpenetrations and floating objects new since the last one.

        Each is located at the last edit of one of its objects since then (else at ``command``); the
        input scene's own problems are not the script's. Only with ``physics`` options.
        """
        shapes = lambda scene: [(obj.id, obj.primitives) for obj in scene.objects]  # noqa: E731
        if self.physics is None or shapes(self.checked) == shapes(self.scene):
            return
        if self.known_problems is None:
            self.known_problems = {key for key, _ in contact.check_physics(self.checked, self.physics).problems}
        problems = contact.check_physics(self.scene, self.physics).problems
        step = f"render {command.name!r}" if isinstance(command, language.Render) else f"save {command.path!r}"
        for key, line in problems:
            if key not in self.known_problems:
                edits = [self.changed[i] for i in key[1:] if i in self.changed]
                where = max(edits, key=lambda edit: (edit.line, edit.column)) if edits else command
                self.physics_problems.append(self.error(where.line, where.column, f"{line} (at {step})"))
        self.checked, self.known_problems, self.changed = self.scene, {key for key, _ in problems}, {}

    def axis(self, name):
        return self.scene.up_vector if name == "up" else AXES[name]

    # -- commands ------------------------------------------------------------------------------
    def apply(self, command):
        """Replay ``command``; a problem is raised as an :class:`EditError` and leaves the state as it was."""
        handler = getattr(self, "do_" + type(command).__name__)
        before = self.scene
        try:
            with np.errstate(over="ignore", invalid="ignore"):  # overflow is reported below, as a located error
                handler(command)
            if self.scene is not before:
                self.check_objects(command, before)
                self.note_changes(command, before)
            if isinstance(command, (language.Render, language.Save)):
                self.check_physics(command)
        except (EditError, _Skipped):
            self.scene = before
            new_id = getattr(command, "new_id", None) or getattr(command, "object_id", None)
            if new_id is not None and new_id not in before.ids:
                self.failed_ids.add(new_id)  # later lines naming it are not errors of their own
            raise
        except Sq2imgError as exc:  # an edit the scene refused: report it at the command
            self.scene = before
            raise self.error(command.line, command.column, str(exc)) from None
        if not isinstance(command, language.Render):
            self.pending.append(command)

    def do_SetCamera(self, command):
        if command.name not in self.cameras:
            import difflib

            close = difflib.get_close_matches(command.name, self.cameras, n=1, cutoff=0.6)
            hint = f"did you mean {close[0]!r}?" if close else f"cameras: {', '.join(self.cameras) or 'none'}"
            raise self.error(command.line, command.argument_column, f"unknown camera {command.name!r} ({hint})")
        self.camera = command.name

    def do_SetPrompt(self, command):
        self.prompt = command.prompt

    def do_SetNegative(self, command):
        self.negative = command.negative

    def do_SetStyle(self, command):
        if command.preset:
            if self.styles is None:
                self.styles = load_styles()
            if command.style not in self.styles:
                try:
                    get_style(command.style)
                except Sq2imgError as exc:
                    raise self.error(command.line, command.argument_column, str(exc)) from None
        self.style, self.style_preset = command.style, command.preset

    def do_SetSeed(self, command):
        self.seed = command.seed

    def do_SetLock(self, command):
        self.lock = command.enabled

    def do_SetCarry(self, command):
        self.carry = command.enabled

    def do_Render(self, command):
        if len(command.name) > MAX_NAME_LENGTH:
            message = f"render name {command.name[:40]!r}... is longer than {MAX_NAME_LENGTH} characters; shorten it"
            raise self.error(command.line, command.argument_column, message)
        if command.name in self.render_lines:
            first = self.render_lines[command.name]
            raise self.error(
                command.line,
                command.argument_column,
                f"render name {command.name!r} already used at line {first}; choose another name",
            )
        self.render_lines[command.name] = command.line
        index = sum(isinstance(item, Step) for item in self.items) + 1
        settings = (self.camera, self.prompt, self.negative, self.style, self.style_preset, self.seed, self.lock)
        step = Step(index, command.name, self.scene, *settings, tuple(self.pending), command.line, self.carry)
        self.items.append(step)
        self.pending = []

    def do_Move(self, command):
        ids = self.select(command.selection)
        if command.until_contact:
            self.scene = contact.move_until_contact(self.scene, ids, command.by, self.contact)
        else:
            self.scene = self.scene.move(command.selection.text, by=command.by, to=command.to)

    def do_Drop(self, command):
        ids = self.select(command.selection)
        try:
            self.scene = contact.drop(self.scene, ids, self.contact)
        except contact.NothingBelowError as exc:
            raise self.error(command.line, command.argument_column, str(exc)) from None

    def do_Place(self, command):
        ids, targets = self.select(command.selection), self.select(command.target)
        shared = [i for i in ids if i in targets]
        if shared:
            part = command.target.parts[0]
            message = f"{shared[0]!r} cannot be placed on itself; name another object to place it on"
            raise self.error(part.line, part.column, message)
        self.scene = contact.place_on(self.scene, ids, targets, command.at, self.contact)

    def do_Rotate(self, command):
        self.select(command.selection)
        self.scene = self.scene.rotate(command.selection.text, command.degrees, self.axis(command.axis))

    def do_Scale(self, command):
        self.select(command.selection)
        self.scene = self.scene.scale(command.selection.text, command.factors)

    def do_AddCopy(self, command):
        ids = self.select(command.source)
        if len(ids) != 1:
            part = command.source.parts[0]
            shown = ", ".join(ids[:5]) + (", ..." if len(ids) > 5 else "")
            message = f"copy needs one source object, {command.source.text!r} matches {len(ids)} ({shown}); name one id"
            raise self.error(part.line, part.column, message)
        self.new_id(command)
        self.scene = self.scene.copy(ids[0], command.new_id, command.offset)
        self.deleted.pop(command.new_id, None)

    def do_AddShape(self, command):
        self.new_id(command)
        rotation = (1.0, 0.0, 0.0, 0.0)
        if command.rotation is not None:
            degrees, axis = command.rotation
            rotation = axis_angle_quaternion(self.axis(axis), degrees)
        primitive = Primitive.from_arrays(command.scale, command.exponents, rotation, command.at)
        self.scene = self.scene.add(SceneObject(command.new_id, command.label, (primitive,)))
        self.deleted.pop(command.new_id, None)

    def do_AddImport(self, command):
        source = self.imported_scene(command)
        try:
            obj = source.object(command.object_id)
        except SelectionError as exc:
            raise self.error(command.line, command.argument_column, f"{command.path}: {exc}") from None
        new_id = command.new_id or obj.id
        if new_id in self.scene.ids:
            hint = "add 'as NEW_ID'" if command.new_id is None else "choose another id"
            raise self.error(
                command.line, command.argument_column, f"an object with id {new_id!r} already exists; {hint}"
            )
        obj = placed_object(obj, source, self.scene, command.at)
        self.scene = self.scene.add(dataclasses.replace(obj, id=new_id))
        self.deleted.pop(new_id, None)

    def imported_scene(self, command):
        """The scene file of an ``add FILE#OBJECT``: relative to the script's folder and inside it."""
        where = (command.line, command.argument_column)
        if any(ord(c) < 0x20 or ord(c) == 0x7F for c in command.path):
            shown = terminal_safe(repr(command.path)[:60])
            message = f"save path {shown} has a control character (a newline, NUL); file names may not"
            raise self.error(command.line, command.argument_column, message)
        if not _is_inside(command.path):
            message = f"{command.path!r} must be relative to the script's folder ({self.folder}), without '..'"
            raise self.error(*where, message)
        path = self.folder / command.path
        key = os.path.normpath(path)
        if key not in self.imported:
            try:
                if not path.resolve().is_relative_to(self.folder.resolve()):
                    raise Sq2imgError(f"{path}: resolves outside {self.folder} (a symbolic link?); refusing to read it")
                self.imported[key] = load_scene(path)
            except Sq2imgError as exc:
                self.imported[key] = exc
        found = self.imported[key]
        if isinstance(found, Sq2imgError):
            raise self.error(*where, str(found).splitlines()[0]) from None
        return found

    def do_Delete(self, command):
        ids = self.select(command.selection)
        self.scene = self.scene.delete(command.selection.text)
        self.deleted.update(dict.fromkeys(ids, command.line))

    def do_Describe(self, command):
        self.select(command.selection)
        self.scene = self.scene.describe(command.selection.text, command.prompt)

    def do_Save(self, command):
        if not self.can_save:
            raise self.error(
                command.line, command.argument_column, "save needs an output folder (sq2img edit -o OUTDIR)"
            )
        if not command.path.endswith(".sq.json"):
            message = f"save path {command.path!r} must end in .sq.json; scenes are written as JSON"
            raise self.error(command.line, command.argument_column, message)
        if any(len(part) > MAX_NAME_LENGTH for part in PurePosixPath(command.path).parts):
            message = f"save path {command.path[:40]!r}...: each part may have at most {MAX_NAME_LENGTH} characters"
            raise self.error(command.line, command.argument_column, message)
        if any(ord(c) < 0x20 or ord(c) == 0x7F for c in command.path):
            shown = terminal_safe(repr(command.path)[:60])
            message = f"save path {shown} has a control character (a newline, NUL); file names may not"
            raise self.error(command.line, command.argument_column, message)
        if not _is_inside(command.path):
            message = f"save path {command.path!r} must be relative to the output folder, without '..'"
            raise self.error(command.line, command.argument_column, message)
        key = os.path.normpath(command.path)
        if key in self.saved:
            message = f"{command.path!r} is already saved at line {self.saved[key]}; choose another file name"
            raise self.error(command.line, command.argument_column, message)
        self.saved[key] = command.line
        self.items.append(SaveAction(Path(command.path), self.scene, command))


def placed_object(
    obj: SceneObject, source: Scene, scene: Scene, at: Sequence[float] | np.ndarray | None = None
) -> SceneObject:
    """``obj`` of the scene ``source`` in the frame and units of ``scene``, its bounds centre ``at`` a point.

    With ``at`` None it stays where it is in its own scene (converted: a cm scene's object is scaled
    to a m scene's units, a y-up scene's turned to z up).
    """
    factor = source.metres_per_unit / scene.metres_per_unit
    turn = gltf_from_scene(scene.up)[:3, :3].T @ gltf_from_scene(source.up)[:3, :3]  # source frame -> scene frame
    rotation = tuple(float(v) for v in matrix_to_quaternion(turn))
    origin = (0.0, 0.0, 0.0)
    primitives = tuple(p.transformed(rotation, origin, (factor,) * 3) for p in obj.primitives)
    moved = dataclasses.replace(obj, primitives=primitives)
    if at is None:
        return moved
    offset = np.asarray(at, dtype=np.float64) - moved.bounds().mean(axis=0)
    return dataclasses.replace(
        moved, primitives=tuple(p.transformed((1.0, 0.0, 0.0, 0.0), origin, offset=offset) for p in primitives)
    )


def _commands(script, source):
    """``(commands, parse errors, source, lines)`` of a script given as text, a path or commands."""
    if isinstance(script, os.PathLike):
        source, script = str(script), read_text(script, "edit script")
    if isinstance(script, str):
        lines = script.replace("\r\n", "\n").split("\n")
        return (*language.parse_commands(script, source), source, lines)
    return list(script), [], source, []


def check_script(
    scene: Scene,
    script: str | os.PathLike[str] | Sequence[language.Command],
    *,
    source: str = "<script>",
    cameras: Iterable[str] | None = None,
    styles: dict[str, Style] | None = None,
    camera: str | None = None,
    prompt: str | None = None,
    negative: str | None = None,
    seed: int | None = None,
    style: str | None = None,
    can_save: bool = True,
    lock: bool = False,
    folder: StrPath | None = None,
    carry: bool = False,
    physics: contact.ContactOptions | None = None,
) -> list[Step | SaveAction]:
    """Replay a script on ``scene`` without rendering; return what running it will do.

    Parameters
    ----------
    scene : Scene
        The starting scene (never modified).
    script : str, os.PathLike or sequence of Command
        Script text, a ``.sqe`` path, or commands from :func:`parse_script`.
    source : str
        Name for error messages when ``script`` is text.
    cameras : iterable of str, optional
        Names ``camera NAME`` accepts; default the scene's cameras.
    styles : dict of str to Style, optional
        Presets ``style NAME`` accepts; default those in the prompts folder.
    camera, prompt, negative, seed, style : optional
        Settings before the script changes them; ``prompt``, ``negative`` and ``seed`` default to
        the scene's (seed 0 when it has none). ``style`` is a preset name.
    can_save : bool
        False rejects ``save`` commands (no output folder).
    lock : bool
        Region lock before the script's first ``lock on|off`` (``sq2img edit --lock``).
    carry : bool
        Carry before the script's first ``carry on|off`` (``sq2img edit --carry``).
    folder : path, optional
        Folder that ``add FILE.sq.json#OBJECT`` files are relative to and must stay inside;
        default the script file's folder, or the current one for text.
    physics : sq2img.contact.ContactOptions, optional
        Check the scene at every ``render`` and ``save`` for interpenetrations and floating objects
        (:func:`sq2img.contact.check_physics`) new since the previous one (the input scene's own are
        not the script's): each is one :class:`~sq2img.errors.Sq2imgWarning` located at the last
        edit of its objects, or an error when ``physics.strict``. The precision of ``drop``,
        ``place`` and ``until contact`` is these options' too. None (the default) checks nothing.

    Returns
    -------
    list of Step and SaveAction
        In script order.

    Raises
    ------
    EditError
        For a problem, with its line and column; :class:`~sq2img.edit.EditErrors` (a subclass) when
        there are several: syntax errors and problems of the replay together, in line order, at
        most :data:`~sq2img.edit.language.MAX_ERRORS`. A failing command changes nothing, so the
        replay goes on; lines naming an object whose ``add`` failed are not reported again.
    """
    start = _Start(camera, prompt, negative, seed, style, can_save, lock, folder, carry, physics)
    return _replay(scene, script, source, cameras, styles, start).items


def apply_script(
    scene: Scene,
    script: str | os.PathLike[str] | Sequence[language.Command],
    *,
    source: str = "<script>",
    cameras: Iterable[str] | None = None,
    styles: dict[str, Style] | None = None,
    can_save: bool = False,
    folder: StrPath | None = None,
) -> Scene:
    """The scene after every command of a script, checked as :func:`check_script` does (nothing is written).

    What an editor that records its edits as script lines shows: replaying the lines on the
    starting scene gives this scene exactly.

    Returns
    -------
    Scene

    Raises
    ------
    EditError
        As :func:`check_script`.
    """
    return _replay(scene, script, source, cameras, styles, _Start(can_save=can_save, folder=folder)).scene


def _replay(scene, script, source, cameras, styles, start: _Start):
    """The :class:`_Checker` after every command of ``script`` (see :func:`check_script`)."""
    folder = start.folder
    if folder is None:
        folder = Path(script).parent if isinstance(script, os.PathLike) else Path(".")
    commands, errors, source, lines = _commands(script, source)
    start = dataclasses.replace(
        start,
        folder=folder,
        seed=next(s for s in (start.seed, scene.seed, 0) if s is not None),
        prompt=start.prompt if start.prompt is not None else scene.prompt,
        negative=start.negative if start.negative is not None else scene.negative_prompt,
    )
    checker = _Checker(scene, source, cameras, styles, start)
    style = start.style
    if style is not None and (styles is None or style not in styles):
        get_style(style)  # an unknown preset fails before the script runs
    checker.failed_ids |= {_intended_id(lines[e.line - 1]) for e in errors if 0 < e.line <= len(lines)} - {None}
    for command in commands:
        if len(errors) > language.MAX_ERRORS:
            break
        try:
            checker.apply(command)
        except EditError as exc:
            errors.append(exc)
        except _Skipped:
            pass
    strict = start.physics is not None and start.physics.strict
    language.raise_errors(errors + checker.physics_problems if strict else errors)
    for problem in sorted(checker.physics_problems, key=lambda problem: (problem.line, problem.column)):
        warnings.warn(Sq2imgWarning(str(problem)), stacklevel=3)
    return checker


def run_script(
    scene: Scene,
    script: str | os.PathLike[str] | Sequence[language.Command],
    *,
    outdir: StrPath | None = None,
    **settings: Any,
) -> Iterator[Step]:
    """Check a whole script, then yield one :class:`Step` per ``render`` command.

    The check happens when this function is called, so errors surface before the first step.
    ``save`` commands write their scene, atomically, under ``outdir`` when the iteration reaches
    them. Keyword ``settings`` are those of :func:`check_script`.

    Returns
    -------
    iterator of Step
    """
    plan = check_script(scene, script, can_save=outdir is not None, **settings)
    return _execute(plan, None if outdir is None else Path(outdir))


def _execute(plan, outdir):
    for item in plan:
        if isinstance(item, Step):
            yield item
        else:
            save_scene(item.scene, inside(outdir, item.path, "save path"))
