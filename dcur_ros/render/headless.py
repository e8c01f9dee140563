"""Which OpenGL MuJoCo renders with, headless: EGL, then OSMesa, never a window.

gymnasium reads `MUJOCO_GL` when an environment first renders (unset, it tries glfw first: a
window), and `mujoco.egl` or `mujoco.osmesa`, once imported, bind PyOpenGL to their platform for
the life of the process; a backend that fails may leave a process half-initialised. So each
candidate is tried in a short child process, which imports mujoco with that `MUJOCO_GL`, opens
an offscreen context and renders one frame; the first that works is written into `os.environ`
before this process renders anything. A `MUJOCO_GL` the user set is tried alone and kept.
Nothing here imports mujoco.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import MutableMapping

from dcur_ros.errors import DcurError

HEADLESS = ("egl", "osmesa")
"""The backends tried, in order, when the user did not set MUJOCO_GL."""
PROBE_TIMEOUT_S = 120.0
PROBE = """
import mujoco
model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
with mujoco.Renderer(model, 16, 16) as renderer:
    renderer.update_scene(mujoco.MjData(model))
    assert renderer.render().shape == (16, 16, 3)
"""
"""What a backend must do in the child: import mujoco, open a context, render one frame."""
INSTALL_HINTS = {
    "egl": "libEGL with a driver (Debian/Ubuntu: apt-get install libegl1 libegl-mesa0; or the NVIDIA driver)",
    "osmesa": "libOSMesa (Debian/Ubuntu: apt-get install libosmesa6)",
    "glfw": "a display for glfw (or unset MUJOCO_GL to render headless with EGL or OSMesa)",
}


def probe(backend: str, environ: MutableMapping[str, str] | None = None) -> str | None:
    """None if MuJoCo renders with `backend` in a child process, else the child's last error line."""
    env = dict(os.environ if environ is None else environ)
    env["MUJOCO_GL"] = backend
    if backend in HEADLESS and env.get("PYOPENGL_PLATFORM", backend) != backend:
        # PyOpenGL's platform must match (mujoco.egl and mujoco.osmesa refuse another one).
        env.pop("PYOPENGL_PLATFORM")
    try:
        child = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                               timeout=PROBE_TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        return f"no frame within {PROBE_TIMEOUT_S:.0f} s"
    if child.returncode == 0:
        return None
    lines = [line.strip() for line in child.stderr.splitlines() if line.strip()]
    return lines[-1] if lines else f"exit status {child.returncode}"


_verified: set[str] = set()
"""Backends a probe found working for this process's environment: a report's many videos probe once."""


def _hint(backend: str) -> str:
    return INSTALL_HINTS.get(backend, f"a MUJOCO_GL that mujoco knows (egl, osmesa or glfw), not {backend!r}")


def choose_backend(environ: MutableMapping[str, str] | None = None) -> str:
    """The MUJOCO_GL to render with, set in `environ` (default `os.environ`); a one-line DcurError if none.

    The user's MUJOCO_GL, if set, is checked and kept; otherwise EGL, then OSMesa. Call it before
    this process renders (`check_unimported`: what must not be loaded yet).
    """
    this_process = environ is None or environ is os.environ
    environ = os.environ if environ is None else environ
    chosen = environ.get("MUJOCO_GL", "").strip()
    if this_process and chosen in _verified:
        return chosen
    if chosen:
        failure = probe(chosen, environ)
        if failure is not None:
            raise DcurError(f"MUJOCO_GL={chosen} cannot render here ({failure}); install {_hint(chosen)}")
        if this_process:
            _verified.add(chosen)
        return chosen
    failures = []
    for backend in HEADLESS:
        failure = probe(backend, environ)
        if failure is None:
            environ["MUJOCO_GL"] = backend
            if environ.get("PYOPENGL_PLATFORM", backend) != backend:
                environ.pop("PYOPENGL_PLATFORM")
            if this_process:
                _verified.add(backend)
            return backend
        failures.append(f"{backend}: {failure}")
    raise DcurError(f"no headless OpenGL for MuJoCo ({'; '.join(failures)}); install "
                    f"{INSTALL_HINTS['egl']}, or {INSTALL_HINTS['osmesa']}")


def check_unimported(backend: str) -> None:
    """A DcurError if this process already rendered with the other headless backend.

    mujoco itself may be imported already: gymnasium's renderer picks its context from
    MUJOCO_GL when it opens one. But mujoco.egl and mujoco.osmesa each bind PyOpenGL to their
    platform when imported, and one process cannot hold both.
    """
    others = [name for name in HEADLESS if name != backend and f"mujoco.{name}" in sys.modules]
    if backend in HEADLESS and others:
        raise DcurError(f"this process already rendered with MUJOCO_GL={others[0]}; it cannot render with "
                        f"MUJOCO_GL={backend} too: run `dcur render` in a process of its own")
