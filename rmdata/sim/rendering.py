"""The rendering backends the simulators need, chosen and diagnosed in one place: SAPIEN (ManiSkill3) renders
through Vulkan, MuJoCo (MetaWorld) through an offscreen OpenGL, EGL or OSMesa. Both may live in one process:
ManiSkill imports mujoco too, and mujoco fixes its GL backend when it is first imported, so whoever imports it
first calls ``select_gl_backend`` before. Importing this module imports neither simulator.
"""

from __future__ import annotations

import os
import sys

from rmdata.errors import RendererError

VULKAN_HELP = (
    "SAPIEN (ManiSkill3) found no usable Vulkan device. "
    "On a CPU machine it needs Mesa >= 24 lavapipe: on Debian 12 run "
    "'apt-get install -t bookworm-backports mesa-vulkan-drivers' (after adding the bookworm-backports suite), on "
    "Debian 13 'apt-get install mesa-vulkan-drivers'; with an NVIDIA GPU install its driver. scripts/setup.sh does "
    "this for you.")

EGL_PACKAGES = ("libegl1", "libopengl0", "libegl-mesa0", "libgl1-mesa-dri")
OSMESA_PACKAGES = ("libosmesa6",)
MUJOCO_GL_HELP = (
    "MuJoCo (MetaWorld) found no working offscreen OpenGL: it renders through EGL or OSMesa, on a CPU with Mesa's "
    f"llvmpipe. On Debian/Ubuntu run 'apt-get install {' '.join(EGL_PACKAGES)}' (EGL) or "
    f"'apt-get install {' '.join(OSMESA_PACKAGES)}' (OSMesa, slower to start); scripts/setup.sh installs both. "
    "MUJOCO_GL=egl|osmesa picks one explicitly.")


def _egl_works() -> bool:
    """Can EGL open a device display? The same calls mujoco.egl makes, through ctypes, so that nothing is imported
    with a backend that cannot work (mujoco fixes its backend at import and cannot switch afterwards)."""
    import ctypes as C

    try:
        egl = C.CDLL("libEGL.so.1")
    except OSError:
        return False
    egl.eglGetProcAddress.restype = C.c_void_p
    egl.eglGetProcAddress.argtypes = [C.c_char_p]
    query_addr = egl.eglGetProcAddress(b"eglQueryDevicesEXT")
    display_addr = egl.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
    if not query_addr or not display_addr:
        return False
    query = C.CFUNCTYPE(C.c_uint, C.c_int, C.POINTER(C.c_void_p), C.POINTER(C.c_int))(query_addr)
    get_display = C.CFUNCTYPE(C.c_void_p, C.c_uint, C.c_void_p, C.c_void_p)(display_addr)
    egl.eglInitialize.restype = C.c_uint
    egl.eglInitialize.argtypes = [C.c_void_p, C.POINTER(C.c_int), C.POINTER(C.c_int)]
    devices, n = (C.c_void_p * 16)(), C.c_int(0)
    if not query(16, devices, C.byref(n)):
        return False
    major, minor = C.c_int(), C.c_int()
    for i in range(n.value):
        display = get_display(0x313F, devices[i], None)  # EGL_PLATFORM_DEVICE_EXT
        if display and egl.eglInitialize(display, C.byref(major), C.byref(minor)):
            return True
    return False


def _osmesa_works() -> bool:
    import ctypes

    try:
        ctypes.CDLL("libOSMesa.so.8")
    except OSError:
        return False
    return True


def _imported_backend() -> str:
    """The backend an already imported mujoco fixed: "egl", "osmesa", "glfw" (needs a display) or "none"."""
    context = getattr(sys.modules["mujoco"], "GLContext", None)
    return getattr(context, "__module__", "none").rsplit(".", 1)[-1]


def select_gl_backend() -> str:
    """Set MUJOCO_GL before mujoco is first imported: EGL when it works, else OSMesa; an explicit choice is kept."""
    if "mujoco" in sys.modules:
        return _imported_backend()
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    if _egl_works():
        os.environ["MUJOCO_GL"] = "egl"
    elif _osmesa_works():
        os.environ["MUJOCO_GL"] = "osmesa"
    else:
        raise RendererError(MUJOCO_GL_HELP)
    return os.environ["MUJOCO_GL"]
