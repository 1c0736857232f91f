"""Choosing the OpenGL platform (EGL or OSMesa) and importing pyrender on it.

PyOpenGL binds to one platform when ``OpenGL`` is first imported, read from ``PYOPENGL_PLATFORM``.
So the choice is made here, before anything imports OpenGL, and it holds for the whole process.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
from typing import Any

from ..errors import Sq2imgError

BACKENDS = ("auto", "osmesa", "egl", "raycast")
ENV_VARIABLE = "SQ2IMG_GL"

# Debian packages that provide each platform's shared libraries.
DEBIAN_PACKAGES = {"osmesa": "libosmesa6", "egl": "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1"}
_LIBRARIES = {"osmesa": ("OSMesa", "libOSMesa.so.8", "libOSMesa.so.6"), "egl": ("EGL", "libEGL.so.1")}

_EGL_EXTENSIONS = 0x3055


def requested_backend(name: str | None = None) -> str:
    """The backend asked for, validated.

    An explicit ``osmesa``, ``egl`` or ``raycast`` wins; ``auto`` or None defer to ``$SQ2IMG_GL``
    when it is set, so users can switch the backend of any program without changing its code.
    """
    source = "--gl"
    name = (name or "auto").strip().lower()
    if name == "auto" and os.environ.get(ENV_VARIABLE, "").strip():
        name, source = os.environ[ENV_VARIABLE].strip().lower(), ENV_VARIABLE
    if name not in BACKENDS:
        raise Sq2imgError(f"unknown GL backend {name!r} (from {source}); use one of {', '.join(BACKENDS)}")
    return name


def _load_library(platform):
    for candidate in _LIBRARIES[platform]:
        path = ctypes.util.find_library(candidate) if "." not in candidate else candidate
        if not path:
            continue
        try:
            return ctypes.CDLL(path)
        except OSError:
            continue
    return None


def gpu_egl_device_count() -> int:
    """Number of EGL devices backed by a GPU (software devices such as llvmpipe are not counted).

    Uses ``eglQueryDevicesEXT`` through ctypes, so it does not import PyOpenGL. 0 when libEGL or
    the device-enumeration extension is missing.
    """
    egl = _load_library("egl")
    if egl is None:
        return 0
    egl.eglGetProcAddress.restype = ctypes.c_void_p
    egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    query_devices = egl.eglGetProcAddress(b"eglQueryDevicesEXT")
    query_string = egl.eglGetProcAddress(b"eglQueryDeviceStringEXT")
    if not query_devices or not query_string:
        return 0
    query_devices = ctypes.CFUNCTYPE(
        ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_int)
    )(query_devices)
    query_string = ctypes.CFUNCTYPE(ctypes.c_char_p, ctypes.c_void_p, ctypes.c_int)(query_string)
    devices = (ctypes.c_void_p * 16)()
    count = ctypes.c_int(0)
    if not query_devices(16, devices, ctypes.byref(count)):
        return 0
    gpus = 0
    for device in devices[: count.value]:
        extensions = (query_string(device, _EGL_EXTENSIONS) or b"").decode(errors="replace")
        if "EGL_MESA_device_software" not in extensions:
            gpus += 1
    return gpus


def bound_platform() -> str | None:
    """The GL platform PyOpenGL is already bound to in this process (``"osmesa"``/``"egl"``), or None."""
    current = os.environ.get("PYOPENGL_PLATFORM")
    return current if "OpenGL" in sys.modules and current in ("osmesa", "egl") else None


def resolve_backend(name: str | None = None) -> str:
    """The concrete backend for a request.

    ``auto`` becomes the platform this process already uses, else ``egl`` when a GPU EGL device is
    present, else ``osmesa`` (after ``$SQ2IMG_GL``, see :func:`requested_backend`).
    """
    name = requested_backend(name)
    if name == "auto":
        return bound_platform() or ("egl" if gpu_egl_device_count() > 0 else "osmesa")
    return name


def import_pyrender(platform: str) -> Any:
    """Import pyrender bound to ``platform`` (``"osmesa"`` or ``"egl"``).

    Raises
    ------
    Sq2imgError
        When the platform's libraries are missing (naming the Debian packages to install), or when
        OpenGL was already imported in this process for another platform.
    """
    current = os.environ.get("PYOPENGL_PLATFORM")
    if "OpenGL" in sys.modules and current != platform:
        raise Sq2imgError(
            f"OpenGL is already loaded for platform {current or 'default'!r} in this process, so the {platform!r}"
            f" backend cannot be used; pick one backend per process (--gl or {ENV_VARIABLE})"
        )
    if _load_library(platform) is None:
        raise Sq2imgError(
            f"the {platform} GL backend needs its system libraries: sudo apt-get install {DEBIAN_PACKAGES[platform]}"
            f" (or use --gl raycast, which needs no GL)"
        )
    os.environ["PYOPENGL_PLATFORM"] = platform
    import numpy as np

    if not hasattr(np, "infty"):
        np.infty = np.inf  # type: ignore[attr-defined]  # pyrender 0.1.45 still uses np.infty, removed in numpy 2
    import pyrender

    return pyrender
