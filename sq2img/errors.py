"""Errors that sq2img reports to users.

Anything the user can fix (a malformed file, a bad option, a missing model or GL library) is a
:class:`Sq2imgError`. Its message is one line saying what is wrong, where, and how to fix it; the
CLI prints it and exits with status 2. Everything else is a bug and keeps its traceback.

Library messages name the parameters to change in backticks (```controlnet_scale```,
```controlnets['seg']```); the CLI shows its own option for each instead (``--controlnet-scale``,
``--controlnet-seg``).
"""


class Sq2imgError(Exception):
    """A problem with the user's input or environment, reported as one line."""


class ModelUnavailable(Sq2imgError):
    """A model that is neither a local folder nor obtainable from the Hugging Face hub."""


class Sq2imgWarning(UserWarning):
    """Something the user may want to fix that does not stop the work (one line, e.g. unknown seg labels)."""


def reason(exc: BaseException, length: int = 160) -> str:
    """The first line of ``exc``'s message, at most ``length`` characters (its type's name when it has none),
    to quote a library's error inside a one-line message."""
    text = str(exc)
    return text.splitlines()[0][:length] if text.strip() else type(exc).__name__
