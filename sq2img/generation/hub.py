"""Where a model name points, and whether the Hugging Face hub can be asked for it.

A name is a local file or folder (:func:`is_local`, :func:`looks_like_path`) or a hub id. Hub ids are
read through the hub cache; downloads are off with ``offline`` or ``HF_HUB_OFFLINE``, and when the hub
cannot be reached (:func:`hub_reachable`, probed once a minute) loads use the cache at once
(:func:`local_files_only`) instead of retrying for half a minute.
"""

import os
import time
from pathlib import Path

from ..errors import Sq2imgError


def is_offline(offline: bool | None = None) -> bool:
    """Whether downloads are off: ``offline`` when given, else the ``HF_HUB_OFFLINE`` variable."""
    if offline is not None:
        return bool(offline)
    return os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in ("1", "true", "yes", "on")


HUB_PROBE_TIMEOUT = 1.5  # seconds; huggingface_hub itself retries an unreachable hub for ~25 s


HUB_PROBE_TTL = 60.0  # a long-running process asks again after this many seconds


_HUB_PROBES: dict = {}


def hub_reachable(timeout: float = HUB_PROBE_TIMEOUT) -> bool:
    """Whether the Hugging Face hub answers an HTTP request within ``timeout`` s.

    Asked through huggingface_hub's own session (its endpoint, proxies and certificates), in a
    thread, so that a resolver that hangs costs at most ``timeout`` too; a TCP connection alone is
    not enough (middleboxes accept any). An answer of 500 or more counts as unreachable (the hub
    is down). The answer is kept for :data:`HUB_PROBE_TTL` seconds.
    """
    import threading

    from huggingface_hub import constants
    from huggingface_hub.utils import get_session

    endpoint = constants.ENDPOINT
    known = _HUB_PROBES.get(endpoint)
    if known is not None and time.monotonic() - known[0] < HUB_PROBE_TTL:
        return known[1]
    answer = []

    def probe():
        try:
            answer.append(get_session().head(endpoint, timeout=timeout).status_code < 500)
        except Exception:  # no network, DNS, TLS, proxy, timeout: all mean "cannot be reached"
            answer.append(False)

    thread = threading.Thread(target=probe, daemon=True, name="sq2img-hub-probe")
    thread.start()
    thread.join(timeout)
    _HUB_PROBES[endpoint] = (time.monotonic(), bool(answer and answer[0]))
    return _HUB_PROBES[endpoint][1]


def is_local(name: object) -> bool:
    """Whether ``name`` is an existing folder or file (so loading it needs no hub)."""
    return Path(str(name)).expanduser().exists()


FILE_SUFFIXES = (".safetensors", ".ckpt", ".bin", ".pt", ".pth", ".json")


def looks_like_path(name: object) -> bool:
    """Whether ``name`` is meant as a local file or folder, not a hub id (``owner/name``).

    A path starts with ``/``, ``./``, ``../`` or ``~``, ends with a weights suffix (``.safetensors``),
    has more than one ``/`` or a Windows separator; ``owner/name`` stays a hub id, as on the Hub.
    """
    text = str(name)
    return (
        text in (".", "..")
        or text.startswith(("/", "./", "../", "~", ".\\", "..\\"))
        or text.lower().endswith(FILE_SUFFIXES)
        or text.count("/") > 1
        or (os.sep != "/" and os.sep in text)
    )


def missing_path(name: object, parameter: str) -> Sq2imgError:
    """The one-line error for a local model path (:func:`looks_like_path`) that does not exist."""
    return Sq2imgError(f"no such file or folder: {name} ({parameter}); check the path, or give a hub id (owner/name)")


def local_files_only(offline: bool | None = None, *names: object) -> bool:
    """Whether loads must stay in the cache: downloads are off, or the hub cannot be reached.

    The hub is probed (at most :data:`HUB_PROBE_TIMEOUT` s, once a minute) only when downloads
    are on and some of ``names`` is a hub id; with no ``names`` it always is.
    """
    if is_offline(offline):
        return True
    if names and all(is_local(name) for name in names):
        return False
    return not hub_reachable()


def hub_state(offline: bool | None) -> str:
    """Why the hub was not asked: downloads off (``offline``/HF_HUB_OFFLINE), or the hub could not be reached."""
    if is_offline(offline):
        return "downloads are off (`offline` or HF_HUB_OFFLINE)"
    return "the Hub could not be reached"


def hub_cache_folder() -> str:
    """The Hugging Face hub cache folder that downloads go to and offline loads look in."""
    from huggingface_hub import constants

    return constants.HF_HUB_CACHE


def hub_failure_reason(exc: BaseException) -> str | None:
    """None when the hub was unreachable or not asked (offline), else a short description of ``exc``."""
    from huggingface_hub import errors as hub_errors

    if isinstance(exc, hub_errors.LocalEntryNotFoundError):
        return None
    return f"{type(exc).__name__}: {str(exc).splitlines()[0][:160]}" if str(exc) else type(exc).__name__


def hub_revision(name: object, filename: str, cache_dir: str | Path | None = None) -> str | None:
    """The commit of the cached hub snapshot holding ``name``'s ``filename``; None for local models and uncached ids."""
    if is_local(name):
        return None
    from huggingface_hub import try_to_load_from_cache

    path = try_to_load_from_cache(str(name), filename, cache_dir=cache_dir)
    if not isinstance(path, str) or Path(path).parent.parent.name != "snapshots":
        return None
    return Path(path).parent.name


def hub_files(name: object, offline: bool | None = None) -> list[str]:
    """The files of hub repository ``name``: listed by the hub when reachable, else the cached snapshot's."""
    from huggingface_hub import list_repo_files, snapshot_download

    if not local_files_only(offline, name):
        try:
            return list_repo_files(str(name))
        except Exception:  # a listing is an optimisation; the cache below still answers
            pass
    try:
        snapshot = Path(snapshot_download(str(name), local_files_only=True))
    except Exception:  # not cached: nothing known
        return []
    return [path.relative_to(snapshot).as_posix() for path in snapshot.rglob("*") if path.is_file()]
