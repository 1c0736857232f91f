"""The scene-edit language: ``.sqe`` text -> a list of typed commands, each knowing its line and column.

The grammar lives in ``grammar.lark`` beside this module. Parsing checks only what the text alone
can tell (syntax, numbers in range); whether selections, cameras and styles exist is the job of
:func:`sq2img.edit.check_script`, which replays the commands against a scene.
"""

import difflib
import functools
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from importlib import resources

from ..errors import Sq2imgError
from ..io import StrPath, read_text
from ..limits import SEED_RANGE
from ..validate import EXPONENT_RANGE

MAX_SEED = SEED_RANGE[1]


MAX_ERRORS = 20
"""Problems of one script reported together (as a compiler does); the checker stops after these."""


class EditError(Sq2imgError):
    """A problem in an edit script, reported as ``<file>:<line>:<column>: <message>``."""

    def __init__(self, source: str, line: int, column: int, message: str):
        self.source, self.line, self.column, self.message = source, line, column, message
        super().__init__(f"{source}:{line}:{column}: {message}")

    @property
    def errors(self) -> "tuple[EditError, ...]":
        """Every problem found (this one alone; see :class:`EditErrors`)."""
        return (self,)

    def __reduce__(self):  # picklable (to cross process boundaries) despite its own constructor arguments
        return type(self), (self.source, self.line, self.column, self.message)


class EditErrors(EditError):
    """Several problems of one script, in line order (at most :data:`MAX_ERRORS`).

    Its location and message are the first problem's and its text one line, ``<first> (and N more
    errors)``; ``errors`` holds every :class:`EditError`, each one line. ``more`` is True when the
    checker stopped at :data:`MAX_ERRORS` and the script may hold further problems.
    """

    def __init__(self, errors: Iterable[EditError], more: bool = False):
        self._errors, self.more = tuple(errors), bool(more)
        first = self._errors[0]
        super().__init__(first.source, first.line, first.column, first.message)
        count = f"{len(self._errors) - 1}{' or more' if more else ''}"
        self.args = (f"{first} (and {count} more errors)",)

    @property
    def errors(self) -> tuple[EditError, ...]:
        return self._errors

    def __reduce__(self):
        return type(self), (self._errors, self.more)

    @property
    def summary(self) -> str:
        """``<file>: N errors`` (``first N errors`` when the checker stopped early)."""
        if self.more:
            return f"{self.source}: stopped after the first {len(self._errors)} errors; fix these and run again"
        return f"{self.source}: {len(self._errors)} errors; fix them and run again"


def raise_errors(errors: Iterable[EditError]) -> None:
    """Raise the problems found: nothing for none, the :class:`EditError` for one, else :class:`EditErrors`."""
    errors = sorted(errors, key=lambda error: (error.line, error.column))
    if len(errors) == 1:
        raise errors[0]
    if errors:
        raise EditErrors(errors[:MAX_ERRORS], more=len(errors) > MAX_ERRORS)


# -- commands ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Selector:
    """One comma-separated part of a selection: an id, a glob or ``label:NAME``, with its column."""

    text: str
    line: int
    column: int


@dataclass(frozen=True)
class Selection:
    """The objects a command acts on; ``text`` is what :meth:`sq2img.scene.Scene.select` takes."""

    parts: tuple

    @property
    def text(self) -> str:
        return ", ".join(part.text for part in self.parts)


@dataclass(frozen=True, kw_only=True)
class Command:
    """Base of every command: where it and its first argument start, and its text (without comment)."""

    line: int
    column: int
    text: str
    argument_column: int


@dataclass(frozen=True)
class SetCamera(Command):
    name: str


@dataclass(frozen=True)
class SetPrompt(Command):
    prompt: str


@dataclass(frozen=True)
class SetNegative(Command):
    negative: str


@dataclass(frozen=True)
class SetStyle(Command):
    """``style modern`` names a preset (``preset=True``); ``style "pink living room"`` is free text."""

    style: str
    preset: bool


@dataclass(frozen=True)
class SetSeed(Command):
    seed: int


@dataclass(frozen=True)
class SetLock(Command):
    """``lock on|off``: carried on each step for region-locked regeneration."""

    enabled: bool


@dataclass(frozen=True)
class SetCarry(Command):
    """``carry on|off``: carried on each step; a step that only moved objects keeps their pixels (:mod:`.carry`)."""

    enabled: bool


@dataclass(frozen=True)
class Render(Command):
    name: str


@dataclass(frozen=True)
class Move(Command):
    """Translate ``by`` a vector, or bring the selection's bounds centre ``to`` a point (one is None).

    ``until_contact`` stops a move ``by`` where the selection first touches another object.
    """

    selection: Selection
    by: tuple | None = None
    to: tuple | None = None
    until_contact: bool = False


@dataclass(frozen=True)
class Drop(Command):
    """``drop SEL``: lower each selected object along up until it rests on what is below it, or the floor."""

    selection: Selection


@dataclass(frozen=True)
class Place(Command):
    """``place SEL on TARGET [at X Y]``: rest the selection on the target's top surface.

    ``at`` is the horizontal point (None: the selection's own place when it stands over the
    target, else the target's centre).
    """

    selection: Selection
    target: Selection
    at: tuple | None = None


@dataclass(frozen=True)
class Rotate(Command):
    selection: Selection
    degrees: float
    axis: str


@dataclass(frozen=True)
class Scale(Command):
    selection: Selection
    factors: tuple


@dataclass(frozen=True)
class AddCopy(Command):
    new_id: str
    source: Selection
    offset: tuple


@dataclass(frozen=True)
class AddShape(Command):
    """A new one-primitive object; ``rotation`` is ``(degrees, axis)`` or None."""

    new_id: str
    label: str
    scale: tuple
    exponents: tuple
    at: tuple
    rotation: tuple | None = None


@dataclass(frozen=True)
class AddImport(Command):
    """``add FILE.sq.json#OBJECT [as ID] [at X Y Z]``: an object of another scene file.

    ``path`` is as written (relative to the script's folder); ``new_id`` is None to keep the
    object's id; ``at`` (or None to keep its place) is where its bounds centre goes.
    """

    path: str
    object_id: str
    new_id: str | None = None
    at: tuple | None = None


@dataclass(frozen=True)
class Delete(Command):
    selection: Selection


@dataclass(frozen=True)
class Describe(Command):
    """``describe SEL "green velvet sofa"``: the selected objects' own prompt (applied inside their masks)."""

    selection: Selection
    prompt: str


@dataclass(frozen=True)
class Save(Command):
    path: str


# -- parsing -------------------------------------------------------------------------------------
@functools.cache
def _parser():
    import lark

    grammar = resources.files(__package__).joinpath("grammar.lark").read_text(encoding="utf-8")
    return lark.Lark(grammar, parser="lalr", lexer="contextual", propagate_positions=True, maybe_placeholders=False)


_TERMINAL_NAMES = {
    "NUMBER": "a number",
    "STRING": 'a "quoted string"',
    "NAME": "a name (letters, digits, _ . -)",
    "SELECTOR": "an object (id, glob or label:NAME)",
    "AXIS": "an axis (up, x, y or z)",
    "SWITCH": "on or off",
    "SCENE_REF": "FILE.sq.json#OBJECT",
    "_NL": "end of line",
    "_COMMA": "','",
    "$END": "end of file",
}
_ESCAPES = {'"': '"', "\\": "\\", "n": "\n", "t": "\t"}


_COMMAND_TERMINALS = (
    "_ADD _CAMERA _CARRY _DELETE _DESCRIBE _DROP _LOCK _MOVE _NEGATIVE _PLACE _PROMPT _RENDER _ROTATE _SAVE _SCALE"
    " _SEED _STYLE"
).split()
COMMANDS = tuple(name[1:].lower() for name in _COMMAND_TERMINALS)


def _describe_expected(names):
    words = set()
    for name in names:
        if name in _TERMINAL_NAMES:
            words.add(_TERMINAL_NAMES[name])
        elif name.startswith("_"):  # a keyword terminal such as _BY
            words.add(repr(name[1:].lower()))
    words = sorted(words)
    if len(words) > 1:
        return ", ".join(words[:-1]) + " or " + words[-1]
    return words[0] if words else "something else"


def _offending_word(lines, line, column):
    """The word starting at (line, column), or the single character there when it starts no word."""
    text = lines[line - 1] if 0 < line <= len(lines) else ""
    match = re.match(r'[^\s,#"]+', text[column - 1 :])
    return match.group(0) if match else text[column - 1 : column]


def _syntax_error(exc, source, lines):
    import lark

    line, column = exc.line, exc.column
    # The parser's own table merges look-aheads of similar states; replaying the state is exact.
    interactive = getattr(exc, "interactive_parser", None)
    accepted = interactive.accepts() if interactive is not None else None
    if isinstance(exc, lark.UnexpectedToken):
        expected = accepted or exc.expected
        got = "end of line" if exc.token.type == "_NL" else repr(_offending_word(lines, line, column) or str(exc.token))
    elif isinstance(exc, lark.UnexpectedCharacters):
        expected = accepted or exc.allowed
        text = lines[line - 1] if 0 < line <= len(lines) else ""
        if text[column - 1 : column] == '"':
            return EditError(source, line, column, 'unterminated string; close it with " on the same line')
        got = repr(_offending_word(lines, line, column))
    else:  # UnexpectedEOF cannot follow the final newline, but keep the message useful.
        return EditError(source, max(line, 1), max(column, 1), "unexpected end of file")
    if set(_COMMAND_TERMINALS) <= set(expected):
        close = difflib.get_close_matches(_offending_word(lines, line, column), COMMANDS, n=1, cutoff=0.6)
        hint = f" (did you mean {close[0]!r}?)" if close else f" (commands: {', '.join(COMMANDS)})"
        return EditError(source, line, column, f"unknown command {got}{hint}")
    return EditError(source, line, column, f"expected {_describe_expected(expected)}, got {got}")


def _unquote(token, source):
    body = str(token)[1:-1]

    def replace(match):
        char = match.group(1)
        if char not in _ESCAPES:
            column = token.column + 1 + match.start()
            raise EditError(
                source, token.line, column, f"unknown escape '\\{char}' in string; use \\\" \\\\ \\n or \\t"
            )
        return _ESCAPES[char]

    return re.sub(r"\\(.)", replace, body)


class _Builder:
    """Turns parse-tree nodes into commands, checking values the text alone decides."""

    def __init__(self, source, lines):
        self.source, self.lines = source, lines

    def error(self, token, message):
        return EditError(self.source, token.line, token.column, message)

    def number(self, token, *, positive=False, what="value"):
        value = float(token)
        if not math.isfinite(value):
            raise self.error(token, f"{what} must be a finite number, got {token}")
        if positive and value <= 0:
            raise self.error(token, f"{what} must be > 0, got {token}")
        return value

    def vector(self, tree, **limits):
        return tuple(self.number(t, **limits) for t in tree.children)

    def selection(self, tree):
        return Selection(tuple(Selector(str(t), t.line, t.column) for t in tree.children))

    def build(self, tree):
        meta = tree.meta
        text = self.lines[meta.line - 1][meta.column - 1 :]
        text = re.sub(r"\s+", " ", strip_comment(text)).strip()
        first = next(tree.scan_values(lambda value: hasattr(value, "column")), None)
        argument_column = first.column if first is not None else meta.column
        where = {"line": meta.line, "column": meta.column, "text": text, "argument_column": argument_column}
        return getattr(self, tree.data)(tree.children, where)

    # One method per grammar rule; ``args`` are the rule's children (keywords are filtered out).
    def camera(self, args, where):
        return SetCamera(str(args[0]), **where)

    def prompt(self, args, where):
        return SetPrompt(_unquote(args[0], self.source), **where)

    def negative(self, args, where):
        return SetNegative(_unquote(args[0], self.source), **where)

    def style(self, args, where):
        token = args[0]
        if token.type == "STRING":
            style = _unquote(token, self.source).strip()
            if not style:
                raise self.error(token, 'empty style; write style "some words" or a preset name')
            return SetStyle(style, preset=False, **where)
        return SetStyle(str(token), preset=True, **where)

    def seed(self, args, where):
        token = args[0]
        text = str(token)
        if not re.fullmatch(r"\+?\d{1,20}", text) or int(text) > MAX_SEED:  # 20 digits: int() never sees 5000
            shown = text if len(text) <= 24 else f"a {len(text)}-character number"
            raise self.error(token, f"seed must be a whole number from 0 to {MAX_SEED}, got {shown}")
        return SetSeed(int(token), **where)

    def render(self, args, where):
        return Render(str(args[0]), **where)

    def move_by(self, args, where):
        until_contact = len(args) > 2  # the until_contact rule's node
        return Move(self.selection(args[0]), by=self.vector(args[1]), until_contact=until_contact, **where)

    def move_to(self, args, where):
        return Move(self.selection(args[0]), to=self.vector(args[1]), **where)

    def rotate(self, args, where):
        return Rotate(self.selection(args[0]), self.number(args[1], what="angle"), str(args[2]), **where)

    def scale(self, args, where):
        factors = tuple(self.number(t, positive=True, what="scale factor") for t in args[1:])
        return Scale(self.selection(args[0]), factors if len(factors) == 3 else factors * 3, **where)

    def add_copy(self, args, where):
        offset = self.vector(args[2]) if len(args) > 2 else (0.0, 0.0, 0.0)
        return AddCopy(str(args[0]), self.selection(args[1]), offset, **where)

    def add_shape(self, args, where):
        new_id, rest = str(args[0]), list(args[1:])
        label = new_id
        if not hasattr(rest[0], "data"):  # the optional label token
            token = rest.pop(0)
            label = _unquote(token, self.source) if token.type == "STRING" else str(token)
            if not label.strip():
                raise self.error(token, 'empty label; give the object a category such as "box"')
        scale_tree, e1, e2, at_tree, *rotated = rest
        low, high = EXPONENT_RANGE
        exponents = []
        for token in (e1, e2):
            value = self.number(token, what="exponent")
            if not low <= value <= high:
                raise self.error(token, f"exponent must be in [{low:g}, {high:g}], got {token}")
            exponents.append(value)
        rotation = None
        if rotated:
            degrees_token, axis = rotated[0].children
            rotation = (self.number(degrees_token, what="angle"), str(axis))
        scale = self.vector(scale_tree, positive=True, what="semi-axis")
        return AddShape(new_id, label, scale, tuple(exponents), self.vector(at_tree), rotation, **where)

    def add_import(self, args, where):
        token, rest = args[0], list(args[1:])
        reference = _unquote(token, self.source) if token.type == "STRING" else str(token)
        path, _, object_id = reference.rpartition("#")
        if not path.endswith(".sq.json") or not object_id:
            raise self.error(token, f'expected FILE.sq.json#OBJECT, got {reference!r}; e.g. add "room.sq.json#sofa"')
        new_id = str(rest.pop(0)) if rest and not hasattr(rest[0], "data") else None
        at = self.vector(rest[0]) if rest else None
        return AddImport(path, object_id, new_id, at, **where)

    def delete(self, args, where):
        return Delete(self.selection(args[0]), **where)

    def save(self, args, where):
        token = args[0]
        path = _unquote(token, self.source)
        if not path.strip():
            raise self.error(token, 'empty file name; write save "name.sq.json"')
        return Save(path, **where)

    def lock(self, args, where):
        return SetLock(str(args[0]) == "on", **where)

    def carry(self, args, where):
        return SetCarry(str(args[0]) == "on", **where)

    def drop(self, args, where):
        return Drop(self.selection(args[0]), **where)

    def place(self, args, where):
        at = tuple(self.number(token) for token in args[2:]) or None
        return Place(self.selection(args[0]), self.selection(args[1]), at, **where)

    def describe(self, args, where):
        token = args[1]
        prompt = _unquote(token, self.source).strip()
        if not prompt:
            raise self.error(token, 'empty description; write describe OBJECT "green velvet sofa"')
        return Describe(self.selection(args[0]), prompt, **where)


def strip_comment(text: str) -> str:
    """``text`` up to a ``#`` that is outside double quotes and not that of ``FILE.sq.json#OBJECT``."""
    match = re.match(r'(?:[^"#]|"(?:\\.|[^"\\])*"|(?<=\.sq\.json)#)*', text)
    return match.group(0)  # type: ignore[union-attr]  # a starred pattern matches any text


def _parse_lines(text, source, lines):
    """Syntax errors of every line, and the parse tree of the text without those lines.

    Commands never span lines, so a line that does not parse alone is the whole error: each is
    reported, and the rest is parsed again with those lines blanked (line numbers kept).
    """
    import lark

    errors = []
    for number, line in enumerate(lines, start=1):
        try:
            _parser().parse(line + "\n")
        except lark.UnexpectedInput as exc:
            error = _syntax_error(exc, source, [line])
            errors.append(EditError(source, number, error.column, error.message))
            lines[number - 1] = ""
            if len(errors) > MAX_ERRORS:
                return errors, None
    return errors, _parser().parse("\n".join(lines) + "\n")


def parse_commands(text: str, source: str = "<script>") -> tuple[list[Command], list[EditError]]:
    """Every command that parses, and the problems of the others: ``(commands, errors)``.

    What :func:`parse_script` raises is ``errors``; :func:`sq2img.edit.check_script` goes on to
    check the commands, so one run reports a script's syntax errors and unknown names together.
    """
    import lark

    if not isinstance(text, str):
        raise TypeError(f"script text must be str, got {type(text).__name__}")
    text = text.replace("\r\n", "\n")
    lines = text.split("\n")
    try:
        tree, errors = _parser().parse(text + "\n"), []
    except lark.UnexpectedInput:
        errors, tree = _parse_lines(text, source, list(lines))
    if tree is None:
        return [], errors
    builder, commands = _Builder(source, lines), []
    for node in tree.children:
        try:
            commands.append(builder.build(node))
        except EditError as exc:
            errors.append(exc)
    return commands, errors


def parse_script(text: str, source: str = "<script>") -> list[Command]:
    """Parse edit-script text into commands.

    Parameters
    ----------
    text : str
        The script (``.sqe`` contents).
    source : str
        Name used in error messages, usually the file path.

    Returns
    -------
    list of Command
        In script order; each has ``line``, ``column`` (1-based) and ``text``.

    Raises
    ------
    EditError
        For a syntax error or out-of-range value, located by line and column;
        :class:`EditErrors` (a subclass) when there are several, each in ``errors``.
    """
    commands, errors = parse_commands(text, source)
    raise_errors(errors)
    return commands


def read_script(path: StrPath) -> list[Command]:
    """Read and parse an ``.sqe`` file (errors name the file)."""
    from pathlib import Path

    path = Path(path)
    return parse_script(read_text(path, "edit script"), source=str(path))
