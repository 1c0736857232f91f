"""Text shown on a terminal: user-supplied strings with their control characters escaped.

Ids, labels, prompts, camera names and file names come from files anyone can write; printed raw,
an ANSI escape in one can recolour, hide or rewrite the terminal's lines. Every printer (``info``,
``validate``, error lines, progress lines) passes such text through :func:`terminal_safe`.
"""

import re
import unicodedata

_UNSAFE = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029\u200b-\u200f\u202a-\u202e\u2066-\u2069]")


def _escape(match):
    code = ord(match.group())
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def terminal_safe(text: object) -> str:
    """``text`` (any object, via ``str``) with control and bidirectional-override characters escaped.

    ``"\\x1b[31mred"`` becomes ``"\\\\x1b[31mred"``: printable text is kept, escapes are shown, never
    acted on. Other format characters (category ``Cf``) are escaped as well.
    """
    text = _UNSAFE.sub(_escape, str(text))
    if any(unicodedata.category(c) == "Cf" for c in text):
        text = "".join(f"\\u{ord(c):04x}" if unicodedata.category(c) == "Cf" else c for c in text)
    return text
