"""MuJoCo's OpenGL backend, chosen so that ``env.render()`` works headless by default.

MuJoCo's Python bindings read ``MUJOCO_GL`` once, when ``import mujoco`` runs, and default to
GLFW, which needs a display: on a server without one, the first render fails with "an OpenGL
platform library has not been loaded". :func:`ensure_gl_backend` runs before the scene creates
its first renderer. When ``MUJOCO_GL`` is unset and there is no display (Linux without
``DISPLAY`` or ``WAYLAND_DISPLAY``), it takes the first of :data:`HEADLESS_BACKENDS` that
renders in a throw-away subprocess (so that a failed try leaves this process's OpenGL untouched),
sets ``MUJOCO_GL`` to it, points the bindings' context class at it (they picked theirs at
import) and says so once. A ``MUJOCO_GL`` the user set is always kept as it is.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys

from hrc_env.errors import RenderError

#: Headless backends in the order they are tried: EGL (GPU or Mesa's EGL), then OSMesa
#: (software).
HEADLESS_BACKENDS: tuple[str, ...] = ("egl", "osmesa")
#: Seconds a probe subprocess may take (it imports mujoco and renders 16 x 16 pixels).
PROBE_TIMEOUT_S = 120.0

_PROBE = ("import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); "
          "r = mujoco.Renderer(m, 16, 16); r.update_scene(mujoco.MjData(m)); r.render(); "
          "r.close()")
_UNDECIDED = object()
_choice: object = _UNDECIDED


def has_display() -> bool:
    """Whether a window system is available (always assumed off Linux: macOS and Windows
    render without one through CGL and WGL)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def backend_works(backend: str) -> bool:
    """Whether MuJoCo renders with ``backend`` (tried in a subprocess)."""
    env = dict(os.environ, MUJOCO_GL=backend)
    env.pop("PYOPENGL_PLATFORM", None)
    try:
        out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                             timeout=PROBE_TIMEOUT_S, check=False)
    except (OSError, subprocess.SubprocessError):
        return False
    return out.returncode == 0


def use_backend(backend: str) -> None:
    """Make ``backend`` MuJoCo's GL backend in this process, also after ``import mujoco``."""
    os.environ["MUJOCO_GL"] = backend
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    context = importlib.import_module(f"mujoco.{backend}").GLContext
    import mujoco

    mujoco.GLContext = context
    renderer = sys.modules.get(getattr(getattr(mujoco, "Renderer", None), "__module__", ""))
    if renderer is not None:  # the module whose Renderer creates the context
        if getattr(renderer, "gl_context", None) is not None:
            renderer.gl_context.GLContext = context
        if hasattr(renderer, "GLContext"):
            renderer.GLContext = context


def ensure_gl_backend() -> str | None:
    """Choose a headless backend if one is needed (see the module docstring); the chosen
    backend, or None when nothing was changed. Decided once per process.

    Raises:
        RenderError: no display, no ``MUJOCO_GL`` and none of the headless backends works.
    """
    global _choice
    if _choice is not _UNDECIDED:
        return _choice  # type: ignore[return-value]
    if os.environ.get("MUJOCO_GL") or has_display():
        _choice = None
        return None
    for backend in HEADLESS_BACKENDS:
        if backend_works(backend):
            use_backend(backend)
            import gymnasium as gym

            gym.logger.warn(f"no display and MUJOCO_GL unset: rendering with MUJOCO_GL={backend} "
                            "(set MUJOCO_GL to choose another backend)")
            _choice = backend
            return backend
    raise RenderError(
        "cannot render: there is no display (DISPLAY/WAYLAND_DISPLAY unset), MUJOCO_GL is unset, "
        f"and none of the headless backends {', '.join(HEADLESS_BACKENDS)} works here; install "
        "EGL (e.g. libegl1) or OSMesa (libosmesa6), or set MUJOCO_GL")
