"""Headless OpenGL for pyrender: choose the platform before OpenGL is first imported.

PyOpenGL binds its platform (EGL, OSMesa, GLX) at first import, so :func:`select_platform` (or
:func:`import_pyrender`, which calls it) must run before anything imports ``OpenGL`` or
``pyrender``. The preferred platform (``egl`` by default: works on a GPU and on Mesa llvmpipe)
is tried first; if its context cannot be created (probed in a subprocess, since a failed EGL
import cannot be undone in-process), the other is used. A ``PYOPENGL_PLATFORM`` already set to
the preferred platform is trusted as it is (set it to skip the ~1 s probe). Used by the
synthetic camera renderer, the feature renderer and the fused-mesh previews alike, all on
``render.platform``; :data:`CV_TO_GL`, the camera-axis change they all need, is defined here once.
"""

from __future__ import annotations

import os
import subprocess
import sys
from functools import lru_cache
from typing import Any

import numpy as np

from meshedup.errors import EnvironmentUnavailable

PLATFORMS = ("egl", "osmesa")

CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])
"""OpenCV/KITTI camera axes (x right, y down, z forward; :mod:`meshedup.render.camera`) ->
OpenGL camera axes (x right, y up, z backward): ``T_world_cam @ CV_TO_GL`` is the same pose with
OpenGL axes, as pyrender wants it (the matrix is its own inverse)."""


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
    """Set ``PYOPENGL_PLATFORM`` (once per process) and return the platform in use."""
    if preferred not in PLATFORMS:
        raise ValueError(f"render.platform must be one of {PLATFORMS}, got '{preferred}'")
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
