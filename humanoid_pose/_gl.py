"""Choosing MuJoCo's OpenGL backend before anything imports mujoco.

MuJoCo reads ``MUJOCO_GL`` once, when it is first imported, so the choice is made
here, when this module is first imported: every module of the package that imports
mujoco (or mink or dm_control, which import it) imports this one first, in an import
block of its own (``tests/test_layers.py`` checks it). Importing :mod:`humanoid_pose`
itself does neither, so it starts no process and leaves the environment alone; the
choice comes with the first module that needs MuJoCo.

* ``MUJOCO_GL`` already set: it is used as given.
* unset: EGL is probed in a short subprocess (a failed EGL or OSMesa start can
  abort the importing process, so the probe cannot run in-process; it costs
  about half a second, once: the choice is written to ``os.environ`` so child
  processes inherit it); when EGL fails, OSMesa is probed and used with a
  warning; when neither works, ``MUJOCO_GL`` is set to ``"disable"`` (importing
  mujoco still works) and renders raise :class:`~humanoid_pose.errors.RenderError`
  with both probes' reasons.
* mujoco already imported (with ``MUJOCO_GL`` unset, it picked GLFW, which
  needs a display): nothing can change any more; renders say so.
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from collections.abc import Callable, MutableMapping

__all__ = [
    "GL_BACKEND",
    "GL_PROBE_ERRORS",
    "MUJOCO_IMPORTED_FIRST",
    "configure_gl",
    "why_no_rendering",
]

_PROBE_TIMEOUT = 60.0  # Seconds a backend probe may take before it counts as failed.
_PROBE_SCRIPT = """
import mujoco
m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size="1"/></worldbody></mujoco>')
d = mujoco.MjData(m)
with mujoco.Renderer(m, 8, 8) as r:
    r.update_scene(d)
    r.render()
"""


def _probe_backend(backend: str) -> str | None:
    """Try ``backend`` in a subprocess; return None when it works, else the reason."""
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE_SCRIPT],
            env=env,
            capture_output=True,
            text=True,
            timeout=_PROBE_TIMEOUT,
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"{type(exc).__name__}: {exc}"
    if proc.returncode == 0:
        return None
    lines = (proc.stderr or proc.stdout or f"exit status {proc.returncode}").strip().splitlines()
    return lines[-1] if lines else f"exit status {proc.returncode}"


GL_PROBE_ERRORS: dict[str, str] = {}
"""Why each probed backend failed (empty when nothing was probed or all worked)."""


def configure_gl(
    environ: MutableMapping[str, str] | None = None,
    *,
    mujoco_imported: bool | None = None,
    probe: Callable[[str], str | None] = _probe_backend,
) -> str | None:
    """Choose the OpenGL backend before mujoco is imported (see the module docstring).

    Args:
        environ: Environment to read and update (default ``os.environ``).
        mujoco_imported: Whether mujoco was already imported (default: look in
            ``sys.modules``); then nothing can be changed.
        probe: Backend -> None when it works, else the reason (default: a
            subprocess that renders one tiny frame).

    Returns:
        The backend in use (``"egl"``, ``"osmesa"``, ``"glfw"``, ...), or None when
        no backend works (``MUJOCO_GL`` is then set to ``"disable"``, so importing
        mujoco still works and renders raise :class:`RenderError`).
    """
    env = os.environ if environ is None else environ
    imported = "mujoco" in sys.modules if mujoco_imported is None else mujoco_imported
    chosen = env.get("MUJOCO_GL")
    if chosen or imported:
        return chosen or "glfw"  # mujoco's own default when MUJOCO_GL is unset.
    for backend in ("egl", "osmesa"):
        reason = probe(backend)
        if reason is None:
            env["MUJOCO_GL"] = backend
            env["PYOPENGL_PLATFORM"] = backend
            if backend != "egl":
                warnings.warn(
                    f"EGL rendering failed ({GL_PROBE_ERRORS['egl']}); "
                    f"falling back to {backend} (slow software rendering).",
                    RuntimeWarning,
                    stacklevel=2,
                )
            return backend
        if backend == "osmesa" and "glGetError" in reason:  # PyOpenGL found no libOSMesa.
            reason = f"libOSMesa not found ({reason})"
        GL_PROBE_ERRORS[backend] = reason
    env["MUJOCO_GL"] = "disable"
    return None


MUJOCO_IMPORTED_FIRST = "mujoco" in sys.modules and not os.environ.get("MUJOCO_GL")
"""True when mujoco was imported, with MUJOCO_GL unset, before this module."""

GL_BACKEND: str | None = configure_gl()
"""The OpenGL backend mujoco renders with, None when no backend works."""


def why_no_rendering(
    environ: MutableMapping[str, str] | None = None,
    probe: Callable[[str], str | None] = _probe_backend,
) -> str | None:
    """Why this process's OpenGL backend cannot render, or None when it can.

    For a command that renders at its end (``learn``): asked before its search, a
    backend that does not work (``MUJOCO_GL=osmesa`` without OSMesa) is a clear
    error in a second instead of a run that loses its still after minutes. A
    subprocess renders one tiny frame (about half a second), as the choice does.
    """
    env = os.environ if environ is None else environ
    backend = env.get("MUJOCO_GL") or "glfw"
    if backend == "disable":
        reasons = "; ".join(f"{k}: {v}" for k, v in GL_PROBE_ERRORS.items())
        return f"no OpenGL backend works ({reasons or 'MUJOCO_GL=disable'})"
    reason = probe(backend)
    return None if reason is None else f"MUJOCO_GL={backend} does not render here ({reason})"
