"""File output: atomic writes, one lock per output folder, and names that must stay inside a folder.

* :func:`atomic_path` writes through a temporary file ``.<name>.sq2img-tmp-<random><suffix>`` beside
  the target and renames it over the target, so a reader never sees a half-written file and a
  failure leaves the old one. Outputs get the umask's usual mode (``0666 & ~umask``). Each
  temporary file is ``flock``-ed while it is written, so temporary files that a killed run left
  behind (unlocked) are removed by the next run's first write into that folder (once per folder and
  run, as a scan costs a folder's size), and live ones are left alone.
* :func:`output_folder` creates an output folder and holds ``OUT/.sq2img.lock`` for a run, so two
  runs into one folder cannot mix their files; the second gets one line naming the first's pid.
* :func:`refuse_existing` keeps a second run from replacing the images of a first (unless asked).
* :func:`contained` joins a name read from a file (metadata) to a folder, refusing anything that
  is not a plain file name or that resolves outside the folder.

``OSError`` while creating or writing outputs (a full disk, no permission, ``-o`` naming a file)
becomes a one-line :class:`Sq2imgError`. :func:`read_text` gives one-line errors for inputs that
cannot be read.
"""

import contextlib
import errno
import fcntl
import os
import secrets
import stat
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from . import limits
from .errors import Sq2imgError
from .text import terminal_safe

if TYPE_CHECKING:
    import numpy as np

StrPath = str | os.PathLike[str]
"""A file or folder path, as a string or a :class:`~pathlib.Path`."""

TEMP_MARK = ".sq2img-tmp-"
LOCK_NAME = ".sq2img.lock"
MAX_NAME_BYTES = 255 - len(TEMP_MARK) - 16 - 8  # room for the temporary name's dot, mark, token and suffix

_held_locks: dict[Path, list[int]] = {}  # resolved folder -> [fd, depth]: re-entrant within a process
_cleaned: set[str] = set()  # folders already rid of stale temporaries in this run: a scan per write is O(files)


def _reason(exc):
    return exc.strerror or (str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__)


def check_file_name(name: object, what: str = "output file name") -> None:
    """Refuse a file name too long for the file system once the temporary-file prefix is added."""
    if len(os.fsencode(str(name))) > MAX_NAME_BYTES:
        raise Sq2imgError(
            f"{what} {terminal_safe(str(name)[:40])}... is {len(os.fsencode(str(name)))} bytes long; file names"
            f" may have at most {MAX_NAME_BYTES}: choose a shorter name"
        )


def make_folder(folder: StrPath, what: str = "output folder") -> Path:
    """Create ``folder`` (and parents); one-line :class:`Sq2imgError` when it cannot be."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise Sq2imgError(f"{folder}: exists and is not a folder; choose another {what} (-o)") from None
    except OSError as exc:
        raise Sq2imgError(f"{folder}: cannot create the {what} ({_reason(exc)}); choose another -o") from None
    if not folder.is_dir():
        raise Sq2imgError(f"{folder}: exists and is not a folder; choose another {what} (-o)")
    return folder


def check_writable(path: StrPath) -> None:
    """Refuse, before slow work, an output file ``path`` whose folder cannot be created or written."""
    path = Path(path)
    check_file_name(path.name)
    if path.is_dir():
        raise Sq2imgError(f"{path}: is a folder; give a file name for -o")
    make_folder(path.parent)
    probe = path.parent / f".{path.name}{TEMP_MARK}{secrets.token_hex(8)}"
    try:
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        os.unlink(probe)
    except OSError as exc:
        raise Sq2imgError(f"{path}: cannot write ({_reason(exc)}); choose another -o") from None


def check_not_an_input(out: StrPath, inputs: Mapping[str, StrPath | None], option: str = "-o") -> None:
    """Refuse an output file that is one of the ``inputs`` (``{what: path or None}``, e.g. ``{"--labels": ...}``);
    the error asks for another ``option``."""
    target = Path(out).resolve()
    for what, given in inputs.items():
        if given is not None and Path(given).resolve() == target:
            raise Sq2imgError(f"{out}: is the {what} file and would be overwritten; choose another {option}")


def refuse_existing(paths: Iterable[StrPath], folder_parameter: str = "out") -> None:
    """Refuse to replace images an earlier run wrote: raise unless none of ``paths`` exists.

    Generated images are never replaced silently; the caller's ``overwrite`` parameter says
    otherwise. ``folder_parameter`` is how the error names the output folder's parameter.
    """
    existing = [Path(path) for path in paths if Path(path).exists()]
    if existing:
        more = f" and {len(existing) - 1} more" if len(existing) > 1 else ""
        raise Sq2imgError(
            f"{terminal_safe(existing[0])}{more}: written by an earlier run; pass `overwrite` to replace,"
            f" or choose another `{folder_parameter}`"
        )


def remove_stale_temporaries(folder: StrPath) -> int:
    """Delete temporary files of our naming pattern in ``folder`` that no live writer holds; returns how many."""
    removed = 0
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    for entry in entries:
        if not (entry.name.startswith(".") and TEMP_MARK in entry.name) or not entry.is_file(follow_symlinks=False):
            continue
        try:
            fd = os.open(entry.path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)  # a live writer holds it
            continue
        with contextlib.suppress(OSError):
            os.unlink(entry.path)
            removed += 1
        os.close(fd)
    return removed


def _clean_once(folder):
    """:func:`remove_stale_temporaries` on the first write into ``folder`` of a run (batch folders hold 100k files)."""
    key = os.path.abspath(folder)
    if key not in _cleaned:
        remove_stale_temporaries(folder)
        _cleaned.add(key)


@contextlib.contextmanager
def atomic_path(path: StrPath) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` that replaces ``path`` when the block succeeds.

    The temporary file keeps ``path``'s suffix so writers that infer a format from it still work.
    On error the temporary file is removed and ``path`` is left untouched; an ``OSError`` (full disk,
    no permission) becomes a one-line :class:`Sq2imgError` naming ``path``.
    """
    path = Path(path)
    make_folder(path.parent)
    check_file_name(path.name)
    _clean_once(path.parent)
    tmp = path.parent / f".{path.name}{TEMP_MARK}{secrets.token_hex(8)}{path.suffix}"
    fd = None
    try:  # one try from the creation on: a signal (SIGTERM, Ctrl-C) right after os.open still removes the file
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies, as for open()
        except OSError as exc:
            raise Sq2imgError(f"{path}: cannot write ({_reason(exc)}); choose another -o") from None
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield tmp
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, FileNotFoundError):
            raise Sq2imgError(f"{path}: cannot write ({_reason(exc)}); free some space or choose another -o") from None
        raise
    finally:
        if fd is not None:
            os.close(fd)


def atomic_write_bytes(path: StrPath, data: bytes) -> None:
    """Write ``data`` (bytes) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: StrPath, text: str) -> None:
    """Write ``text`` (str, UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def save_png(path: StrPath, array: "np.ndarray") -> None:
    """Write an image array ((H, W) grey or uint16, (H, W, 3) RGB) to ``path`` as PNG, atomically."""
    from PIL import Image

    with atomic_path(path) as tmp:
        Image.fromarray(array).save(tmp, format="PNG")


def _lock_holder(fd):
    with contextlib.suppress(OSError, ValueError):
        return int(os.pread(fd, 32, 0).decode().strip() or "0") or None
    return None


@contextlib.contextmanager
def output_folder(folder: StrPath) -> Iterator[Path]:
    """Create ``folder`` and hold its lock file ``.sq2img.lock`` for the block (re-entrant in one process).

    Stale temporary files in the folder are removed once the lock is held; the lock file is
    removed again at the end, so a finished run leaves only its outputs.

    Raises
    ------
    Sq2imgError
        When another process holds the lock (naming its pid), or the folder cannot be created.
    """
    folder = make_folder(folder)
    key = folder.resolve()
    if key in _held_locks:
        _held_locks[key][1] += 1
        try:
            yield folder
        finally:
            _held_locks[key][1] -= 1
        return
    fd = _acquire(folder)
    try:
        _held_locks[key] = [fd, 1]
        _cleaned.clear()  # a new run: each folder is scanned again on its first write
        remove_stale_temporaries(folder)
        yield folder
    finally:
        _held_locks.pop(key, None)
        with contextlib.suppress(OSError):
            os.unlink(folder / LOCK_NAME)  # while still holding it; a run that opened it meanwhile retries
        os.close(fd)


def _acquire(folder, attempts=5):
    """An fd holding ``folder/.sq2img.lock`` with our pid in it (retrying when the file was replaced meanwhile)."""
    path = folder / LOCK_NAME
    for _ in range(attempts):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise Sq2imgError(
                f"{folder}: cannot write in the output folder ({_reason(exc)}); choose another -o"
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = _lock_holder(fd)
            os.close(fd)
            if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise Sq2imgError(
                    f"{folder}: cannot lock the output folder ({_reason(exc)}); choose another -o"
                ) from None
            pid = f" (pid {holder})" if holder else ""
            raise Sq2imgError(f"{folder} is in use by another sq2img run{pid}; wait or choose another -o") from None
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            return fd
        os.close(fd)  # the holder removed the file as we opened it: lock the new one
    raise Sq2imgError(f"{folder}: the output folder's lock keeps changing; wait or choose another -o")


def check_plain_name(name: object, what: str = "file") -> str:
    """Refuse a ``name`` read from a file that is not a plain file name; returns it as shown in errors.

    A plain name is a non-empty string of at most 255 bytes without separators, ``..``, NUL or other
    control characters (a newline in a file name breaks every line-based listing of the folder).
    """
    shown = terminal_safe(repr(name)[:80])
    if (
        not isinstance(name, str)
        or not name
        or name in (".", "..")
        or any(c in name for c in "/\\")
        or any(ord(c) < 0x20 or ord(c) == 0x7F for c in name)
        or len(name.encode("utf-8", "surrogatepass")) > 255
    ):
        raise Sq2imgError(f"{what} {shown} is not a plain file name; refusing to use it")
    return shown


def contained(folder: StrPath, name: object, what: str = "file") -> Path:
    """``folder / name`` for a ``name`` read from a file, which must be a plain file name inside ``folder``.

    Raises
    ------
    Sq2imgError
        For anything but a non-empty string without separators, ``..`` or NUL, or a name that
        resolves (through symbolic links) outside ``folder``.
    """
    shown = check_plain_name(name, what)
    folder = Path(folder)
    path = folder / str(name)  # a plain name: a str
    try:
        inside = path.resolve().is_relative_to(folder.resolve())
    except (OSError, RuntimeError, ValueError):
        inside = False
    if not inside:
        raise Sq2imgError(f"{what} {shown} resolves outside {folder} (a symbolic link?); refusing to use it")
    return path


def inside(folder: StrPath, relative: StrPath, what: str = "output file") -> Path:
    """``folder / relative`` for a relative path (folders allowed) that must stay inside ``folder``.

    Raises
    ------
    Sq2imgError
        When a control character is in it or it resolves, through ``..`` or symbolic links already
        in ``folder`` (``OUT/lnk -> /elsewhere``), outside ``folder``.
    """
    folder, relative = Path(folder), Path(relative)
    shown = terminal_safe(repr(str(relative))[:80])
    if any(ord(c) < 0x20 or ord(c) == 0x7F for c in str(relative)):
        raise Sq2imgError(f"{what} {shown} has a control character (a newline, NUL); choose a plain name")
    path = folder / relative
    try:
        ok = not relative.is_absolute() and path.resolve().is_relative_to(folder.resolve())
    except (OSError, RuntimeError, ValueError):
        ok = False
    if not ok:
        raise Sq2imgError(
            f"{what} {shown} resolves outside {terminal_safe(folder)} (a symbolic link in it?); refusing to write it"
        )
    return path


def check_input_file(path: StrPath, what: str, limit: int) -> Path:
    """``path`` as a :class:`Path` if it is a regular file of at most ``limit`` bytes (symbolic links followed).

    Devices (``/dev/zero``), FIFOs (a read would hang), sockets and folders are refused before
    anything opens them; so is a file larger than ``limit`` (:mod:`sq2img.limits`), which would be
    read into memory whole.

    Raises
    ------
    Sq2imgError
        One line naming ``path``, ``what`` it should be and the fix.
    """
    path = Path(path)
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise Sq2imgError(f"{terminal_safe(path)}: no such {what}") from None
    except (OSError, ValueError) as exc:  # ValueError: a NUL in the path
        raise Sq2imgError(f"{terminal_safe(path)}: cannot read {what} ({_input_reason(exc)})") from None
    _check_input_stat(path, info, what, limit)
    return path


def _input_reason(exc):
    return exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)[:80]


def _check_input_stat(path, info, what, limit):
    if not stat.S_ISREG(info.st_mode):
        kind = "a folder" if stat.S_ISDIR(info.st_mode) else "a device, FIFO or socket"
        raise Sq2imgError(f"{terminal_safe(path)}: is {kind}, not a regular file; give the {what} as a file")
    if info.st_size > limit:
        _too_large(path, what, f"{info.st_size} bytes", limit)


def _too_large(path, what, size, limit):
    raise Sq2imgError(
        f"{terminal_safe(path)}: the {what} is {size}, more than the {limit} bytes sq2img reads; give a smaller file"
    )


def read_input(path: StrPath, what: str, limit: int) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them (see :func:`check_input_file`).

    Opened without blocking (a FIFO swapped in after a check cannot hang the read) and checked on
    the open file; a file that grows past ``limit`` while read is refused too.
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise Sq2imgError(f"{terminal_safe(path)}: no such {what}") from None
    except (OSError, ValueError) as exc:
        raise Sq2imgError(f"{terminal_safe(path)}: cannot read {what} ({_input_reason(exc)})") from None
    try:
        _check_input_stat(path, os.fstat(fd), what, limit)
    except Sq2imgError:
        os.close(fd)
        raise
    with os.fdopen(fd, "rb") as handle:
        try:
            data = handle.read(limit + 1)
        except OSError as exc:
            raise Sq2imgError(f"{terminal_safe(path)}: cannot read {what} ({_input_reason(exc)})") from None
    if len(data) > limit:  # it grew while read
        _too_large(path, what, f"over {limit} bytes", limit)
    return data


def read_text(path: StrPath, what: str, limit: int | None = None, encoding: str = "utf-8") -> str:
    """The text of ``path`` (a regular file of at most ``limit`` bytes, default
    :data:`sq2img.limits.MAX_TEXT_FILE_BYTES`); one-line :class:`Sq2imgError` calling it ``what``."""
    data = read_input(path, what, limits.MAX_TEXT_FILE_BYTES if limit is None else limit)
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        raise Sq2imgError(
            f"{terminal_safe(path)}: not UTF-8 text (byte {exc.start} cannot be decoded); save the {what} as UTF-8"
        ) from None
