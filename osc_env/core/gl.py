"""Headless rendering by default: pick MuJoCo's OpenGL backend before MuJoCo is imported.

MuJoCo reads `MUJOCO_GL` once, when `mujoco` is first imported, and without it
uses GLFW, which needs a display: in a plain shell on a server `render()`
then fails deep in MuJoCo. `osc_env/__init__.py` calls `choose_backend()`
first thing, which, only when `MUJOCO_GL` is unset, on Linux, with no X11 or
Wayland display and before `mujoco` is imported, picks the first usable of

1. EGL: `libEGL.so.1` loads and initialises a display on an EGL device (the
   same calls MuJoCo's EGL context makes: `eglQueryDevicesEXT`,
   `eglGetPlatformDisplayEXT`, `eglInitialize`; ~30 ms, through ctypes, no
   context created, nothing that can abort the process);
2. OSMesa: `libOSMesa` loads (software rendering);

as dm_control does, and sets `MUJOCO_GL` and `PYOPENGL_PLATFORM` (when unset)
in `os.environ`, so subprocesses inherit the choice. A `PYOPENGL_PLATFORM`
already set to `egl` or `osmesa` restricts the choice to that backend (MuJoCo
refuses the other). With neither usable nothing is set and `render_error()`
says why; the env raises it as one `RuntimeError` when asked for a frame.
A `MUJOCO_GL` set by the user is always left alone.
"""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import MutableMapping

#: Shared libraries tried for each backend, in order.
LIBRARIES: dict[str, tuple[str, ...]] = {
    "egl": ("libEGL.so.1", "libEGL.so"),
    "osmesa": ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"),
}
_EGL_PLATFORM_DEVICE_EXT = 0x313F

#: Why no backend was chosen (None when one was, or when the choice was not ours to make).
_failure: str | None = None


def _load(names: tuple[str, ...]) -> ctypes.CDLL | None:
    for name in names:
        try:
            return ctypes.CDLL(name)
        except OSError:
            continue
    return None


def egl_usable() -> bool:
    """Whether libEGL loads and initialises a display on at least one EGL device."""
    lib = _load(LIBRARIES["egl"])
    if lib is None:
        return False
    try:
        lib.eglGetProcAddress.restype = ctypes.c_void_p
        lib.eglGetProcAddress.argtypes = [ctypes.c_char_p]
        query = lib.eglGetProcAddress(b"eglQueryDevicesEXT")
        get_display = lib.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
        if not query or not get_display:
            return False
        query_devices = ctypes.CFUNCTYPE(
            ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_int)
        )(query)
        platform_display = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p)(
            get_display
        )
        lib.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        lib.eglInitialize.restype = ctypes.c_uint
        lib.eglTerminate.argtypes = [ctypes.c_void_p]
        devices = (ctypes.c_void_p * 16)()
        count = ctypes.c_int(0)
        if not query_devices(16, devices, ctypes.byref(count)):
            return False
        for i in range(count.value):
            display = platform_display(_EGL_PLATFORM_DEVICE_EXT, devices[i], None)
            if display and lib.eglInitialize(display, None, None):
                lib.eglTerminate(display)
                return True
    except (AttributeError, OSError, ctypes.ArgumentError):
        return False
    return False


def osmesa_usable() -> bool:
    """Whether an OSMesa library loads."""
    return _load(LIBRARIES["osmesa"]) is not None


_PROBES = {"egl": egl_usable, "osmesa": osmesa_usable}


def choose_backend(environ: MutableMapping[str, str] | None = None) -> str | None:
    """Set `MUJOCO_GL` to a working headless backend where none is set and no display exists.

    Args:
        environ: the environment to read and update (default `os.environ`).

    Returns:
        The backend MuJoCo will use as far as this module knows: the user's
        `MUJOCO_GL`, the one chosen here, or None (MuJoCo's default, GLFW,
        where a display or another platform makes that the right one, or
        nothing usable: see `render_error`).
    """
    global _failure
    env = os.environ if environ is None else environ
    if env.get("MUJOCO_GL"):
        return env["MUJOCO_GL"]
    if not sys.platform.startswith("linux") or env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"):
        return None
    if "mujoco" in sys.modules and environ is None:
        _failure = "mujoco was imported before osc_env, with MUJOCO_GL unset and no display"
        return None
    platform = env.get("PYOPENGL_PLATFORM", "").lower()
    order = [platform] if platform in _PROBES else ["egl", "osmesa"]
    for backend in order:
        if _PROBES[backend]():
            env["MUJOCO_GL"] = backend
            env.setdefault("PYOPENGL_PLATFORM", backend)
            _failure = None
            return backend
    tried = ", ".join(f"{b} ({', '.join(LIBRARIES[b])})" for b in order)
    _failure = f"MUJOCO_GL is unset, there is no display, and none of {tried} is usable"
    return None


def render_error(cause: BaseException | None = None) -> str:
    """One line saying why no frame could be rendered and what to do."""
    reason = _failure or f"MuJoCo could not create an OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r})"
    detail = f": {type(cause).__name__}: {str(cause).splitlines()[0] if str(cause) else ''}" if cause else ""
    return (
        f"cannot render: {reason}{detail}. Install EGL (libegl1) or OSMesa (libosmesa6), "
        "or set MUJOCO_GL=egl/osmesa (glfw needs a display) before importing mujoco or osc_env"
    )


choose_backend()  # on import: osc_env/__init__.py imports this module before anything imports mujoco
