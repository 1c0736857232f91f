"""Errors that sq2img reports to users.

Anything the user can fix (a malformed file, a bad option, a missing model or GL library) is a
:class:`Sq2imgError`. Its message is one line saying what is wrong, where, and how to fix it; the
CLI prints it and exits with status 2. Everything else is a bug and keeps its traceback.

Library messages name the parameters to change in backticks (```controlnet_scale```,
```controlnets['seg']```); the CLI shows its own option for each instead (``--controlnet-scale``,
``--controlnet-seg``).
"""

from collections.abc import Callable, Iterable, Sequence
from typing import Any, TypeVar

T = TypeVar("T")


class Sq2imgError(Exception):
    """A problem with the user's input or environment, reported as one line."""


class ModelUnavailable(Sq2imgError):
    """A model that is neither a local folder nor obtainable from the Hugging Face hub."""


class Problems(Sq2imgError):
    """Every problem one check found, one line each (``problems``): the CLI prints them all, exit 2."""

    def __init__(self, problems: Iterable[str]) -> None:
        self.problems = list(problems)
        more = f" (and {len(self.problems) - 1} more)" if len(self.problems) > 1 else ""
        super().__init__(self.problems[0] + more)


def gather(problems: list[str], check: Callable[..., T], *args: Any, **kwargs: Any) -> T | None:
    """``check(*args, **kwargs)``, or None with its :class:`Sq2imgError` lines added to ``problems`` (a list).

    So that one run reports every problem of a command's inputs instead of the first.
    """
    try:
        return check(*args, **kwargs)
    except Problems as exc:
        problems.extend(exc.problems)
    except Sq2imgError as exc:
        problems.append(str(exc))
    return None


def raise_problems(problems: Sequence[str]) -> None:
    """Raise :class:`Problems` of ``problems`` when there are any (a lone one as itself, one line)."""
    if problems:
        raise Problems(problems)


class Sq2imgWarning(UserWarning):
    """Something the user may want to fix that does not stop the work (one line, e.g. unknown seg labels)."""


class DemoModelWarning(Sq2imgWarning):
    """An image drawn by sq2img's demo model (random weights): said for every image, never folded into one."""


def reason(exc: BaseException, length: int = 160) -> str:
    """The first line of ``exc``'s message, at most ``length`` characters (its type's name when it has none),
    to quote a library's error inside a one-line message."""
    text = str(exc)
    return text.splitlines()[0][:length] if text.strip() else type(exc).__name__
