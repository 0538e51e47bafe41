"""Headless OpenGL for pyrender: choose the platform before OpenGL is first imported.

PyOpenGL binds its platform (EGL, OSMesa, GLX) at first import, so :func:`select_platform` (or
:func:`import_pyrender`, which calls it) must run before anything imports ``OpenGL`` or
``pyrender``. The preferred platform (``egl`` by default: works on a GPU and on Mesa llvmpipe)
is tried first; if its context cannot be created (probed in a subprocess, since a failed EGL
import cannot be undone in-process), the other is used. A ``PYOPENGL_PLATFORM`` already set to
the preferred platform is trusted as it is (set it to skip the ~1 s probe). Used by the
synthetic camera renderer, the feature renderer and the fused-mesh previews alike, all on
``render.platform``; :data:`CV_TO_GL`, the camera-axis change they all need, is defined here once.

Same pixels on every x86-64 CPU: Mesa's llvmpipe compiles its shaders for the CPU it runs on, and
its output depends on the instruction set: with AVX it draws a few edge pixels differently from an
SSE4.1-only CPU (measured: 1-8 pixels of a 310x94 image, up to 14 grey levels), and without
SSE4.1 most pixels move by up to 10 grey levels. :func:`pin_llvmpipe_isa` (run by
:func:`select_platform`, before any GL context exists) therefore sets
``GALLIUM_OVERRIDE_CPU_CAPS=sse4.1`` unless the user has set it: llvmpipe then uses the same
SSE4.1, 128-bit code path on every x86-64 CPU that has SSE4.1 (all since about 2008), a few
per cent slower than AVX2 on the development machine. It has no effect on GPU drivers'
rendering nor off x86 (llvmpipe on ARM takes its own NEON path, which this cannot match). The
SIMD width alone (``LP_NATIVE_VECTOR_WIDTH`` 128 vs 256) changed no pixel (tests/test_cross_isa.py).
"""

from __future__ import annotations

import os
import subprocess
import sys
from functools import lru_cache
from typing import Any

import numpy as np

from meshedup.core.errors import EnvironmentUnavailable
from meshedup.core.isa import is_x86

PLATFORMS = ("egl", "osmesa")

CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])
"""OpenCV/KITTI camera axes (x right, y down, z forward; :mod:`meshedup.render.camera`) ->
OpenGL camera axes (x right, y up, z backward): ``T_world_cam @ CV_TO_GL`` is the same pose with
OpenGL axes, as pyrender wants it (the matrix is its own inverse)."""


LLVMPIPE_CPU_CAPS_ENV = "GALLIUM_OVERRIDE_CPU_CAPS"
LLVMPIPE_CPU_CAPS = "sse4.1"
"""The instruction set llvmpipe is pinned to on x86 (Mesa masks every feature above it: AVX, AVX2,
FMA, F16C, AVX-512), unless ``GALLIUM_OVERRIDE_CPU_CAPS`` is already set."""

def pin_llvmpipe_isa() -> str | None:
    """Set ``GALLIUM_OVERRIDE_CPU_CAPS`` to :data:`LLVMPIPE_CPU_CAPS` on x86 when the user has not
    set it (Mesa reads it when the driver loads, so this must precede the first GL context);
    return the value in effect (None off x86 with none set)."""
    current = os.environ.get(LLVMPIPE_CPU_CAPS_ENV)
    if current is not None:
        return current
    if not is_x86():
        return None
    os.environ[LLVMPIPE_CPU_CAPS_ENV] = LLVMPIPE_CPU_CAPS
    return LLVMPIPE_CPU_CAPS


class RendererUnavailable(EnvironmentUnavailable):
    """No headless OpenGL platform could create a context."""


_PROBE = (
    "import numpy as np; np.infty = np.inf; import pyrender; "
    "r = pyrender.OffscreenRenderer(8, 8); r.delete()"
)


def _probe(platform: str) -> bool:
    env = dict(os.environ, PYOPENGL_PLATFORM=platform)
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=60)
    except subprocess.TimeoutExpired:
        return False
    return res.returncode == 0


@lru_cache(maxsize=1)
def select_platform(preferred: str = "egl") -> str:
    """Set ``PYOPENGL_PLATFORM`` (once per process) and return the platform in use; pins
    llvmpipe's instruction set first (:func:`pin_llvmpipe_isa`)."""
    if preferred not in PLATFORMS:
        raise ValueError(f"render.platform must be one of {PLATFORMS}, got '{preferred}'")
    pin_llvmpipe_isa()
    current = os.environ.get("PYOPENGL_PLATFORM")
    if "OpenGL" in sys.modules:
        if current not in PLATFORMS:
            raise RendererUnavailable(
                "OpenGL was imported before the headless platform was chosen; "
                "call meshedup.render.gl.select_platform() first")
        return current
    if current == preferred:
        return current  # already chosen (by the user or a parent process): no probe
    order = [preferred] + [p for p in PLATFORMS if p != preferred]
    for platform in order:
        if _probe(platform):
            os.environ["PYOPENGL_PLATFORM"] = platform
            return platform
    raise RendererUnavailable(
        f"no headless OpenGL platform works (tried {order}); install libegl1 libegl-mesa0 "
        "libgl1-mesa-dri libosmesa6, or use render.backend=raycast")


def import_pyrender(preferred: str = "egl") -> Any:
    """Import pyrender on the selected platform (with the numpy-2 ``np.infty`` shim)."""
    select_platform(preferred)
    if not hasattr(np, "infty"):
        np.infty = np.inf  # type: ignore[attr-defined]  # pyrender 0.1.45 uses np.infty
    import pyrender

    return pyrender


def gl_renderer_string() -> str:
    """GL vendor and renderer of the current context (e.g. 'Mesa / llvmpipe (LLVM 15...)')."""
    from OpenGL import GL

    def s(v: Any) -> str:
        return v.decode() if isinstance(v, bytes) else str(v)

    return f"{s(GL.glGetString(GL.GL_VENDOR))} / {s(GL.glGetString(GL.GL_RENDERER))}"
