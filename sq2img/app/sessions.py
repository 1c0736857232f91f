"""Page sessions: one output subfolder per page, what a reload restores, and the removal of old ones.

A page's token (16 hex digits) names its folder under the app's output folder; the folder holds
its renders, downloads and :data:`SESSION_FILE` (the scene, the edit script and the gallery), so
a reload in the same browser comes back to where it was.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import time
from collections.abc import Callable, Collection, Sequence
from pathlib import Path

from ..errors import Sq2imgError
from ..io import atomic_write_text, make_folder
from ..limits import check_number
from ..scene import scene_from_dict, scene_to_dict
from . import KEEP_HOURS
from .state import AppState, with_lines

SESSION_FILE = "session.json"
"""A page session's state in its folder: what a reload of the page (same browser) restores."""
SESSION_FORMAT = "sq2img.app-session"
PRUNE_SECONDS = 600
"""Old session folders are looked for at most this often (on a new page)."""


def is_token(text: object) -> bool:
    """Whether ``text`` is a session token: 16 lower-case hex digits (nothing else names a folder)."""
    return isinstance(text, str) and len(text) == 16 and all(c in "0123456789abcdef" for c in text)


class Sessions:
    """The page sessions' folders under ``out``.

    Parameters
    ----------
    out : path
        The app's output folder (one subfolder per session).
    keep_hours : float
        Age after which a session folder nobody used is removed.
    busy : callable, optional
        The tokens of the sessions rendering now (never removed).
    """

    def __init__(
        self,
        out: str | os.PathLike[str],
        keep_hours: float = KEEP_HOURS,
        busy: Callable[[], Collection[str]] = frozenset,
    ) -> None:
        self.out = Path(out).resolve()
        self.keep_hours = check_number(keep_hours, "keep_hours", 0.01, 24 * 365)
        self._busy = busy
        self._pruned = 0.0  # monotonic time of the last look for old sessions

    def folder(self, token: str) -> Path:
        """The output subfolder of one page session (``token``: hex from :meth:`new_token`)."""
        if not is_token(token):
            raise Sq2imgError("this page's session expired; reload the page")
        return self.out / token

    def new_token(self) -> str:
        """A new page session's token (16 hex digits); old sessions' folders are removed now and then."""
        if time.monotonic() - self._pruned > PRUNE_SECONDS:
            self._pruned = time.monotonic()
            self.remove_old()
        return secrets.token_hex(8)

    def remove_old(self, now: float | None = None) -> list[str]:
        """Remove session folders unused for :attr:`keep_hours` (none rendering now); the names removed."""
        now = time.time() if now is None else now
        busy = set(self._busy())
        removed = []
        for folder in self.out.iterdir() if self.out.is_dir() else ():
            if not (folder.is_dir() and is_token(folder.name)) or folder.name in busy:
                continue
            used = max((p.stat().st_mtime for p in (folder, *folder.iterdir())), default=0.0)
            if now - used > self.keep_hours * 3600:
                shutil.rmtree(folder, ignore_errors=True)
                removed.append(folder.name)
        return removed

    def save(self, token: str, state: AppState, gallery: Sequence[str | os.PathLike[str]] | None = None) -> None:
        """Write the page's scene, edit script and gallery (paths; None: as saved) into its session folder."""
        if state.base is None:
            return
        folder = self.folder(token)
        make_folder(folder)
        if gallery is None:
            gallery = [folder / name for name in self._record(token).get("gallery", [])]
        record = {
            "format": SESSION_FORMAT,
            "version": 1,
            "name": state.name,
            "base": scene_to_dict(state.base),
            "lines": list(state.lines),
            "selected": state.selected,
            "gallery": [Path(p).name for p in gallery if Path(p).parent == folder],
        }
        atomic_write_text(folder / SESSION_FILE, json.dumps(record))

    def restore(self, token: str) -> tuple[AppState, list[Path]] | None:
        """``(AppState, gallery paths)`` saved by :meth:`save`, or None (no such session, or unreadable)."""
        record = self._record(token)
        if not record:
            return None
        folder = self.folder(token)
        try:
            state = AppState.loaded(scene_from_dict(record["base"], SESSION_FILE), str(record["name"]))
            lines = [str(line) for line in record["lines"]]
            if lines:
                state = with_lines(state, lines, record.get("selected"))
        except (Sq2imgError, KeyError, TypeError, ValueError):
            return None
        names = [name for name in record.get("gallery", []) if isinstance(name, str) and Path(name).name == name]
        return state, [folder / name for name in names if (folder / name).is_file()]

    def _record(self, token):
        try:
            record = json.loads((self.folder(token) / SESSION_FILE).read_text(encoding="utf-8"))
        except (OSError, ValueError, Sq2imgError):
            return {}
        return record if isinstance(record, dict) and record.get("format") == SESSION_FORMAT else {}
