"""OpenGL backend selection for headless MuJoCo rendering.

MuJoCo and dm_control read ``MUJOCO_GL`` once, when they are first imported, so
:func:`ensure_gl` must run before either is imported. It probes candidate
backends in a subprocess (a broken GL driver can crash or hang the process that
tries it), sets ``MUJOCO_GL`` to the first that renders, and records the result
in ``DREAMSAC_GL_OK`` so later calls, and child processes that inherit the
environment, skip the probe.
"""

from __future__ import annotations

import atexit
import os
import subprocess
import sys
import warnings
import weakref

CACHE_VAR = "DREAMSAC_GL_OK"
PROBE_TIMEOUT_S = 120

# Creates a context, makes it current and renders a lit sphere with mujoco.Renderer.
_PROBE = """
import mujoco
ctx = mujoco.GLContext(64, 64)
ctx.make_current()
model = mujoco.MjModel.from_xml_string(
    "<mujoco><worldbody><geom type='sphere' size='0.1'/></worldbody></mujoco>")
data = mujoco.MjData(model)
mujoco.mj_forward(model, data)
renderer = mujoco.Renderer(model, 64, 64)
renderer.update_scene(data)
image = renderer.render()  # (64, 64, 3) uint8
assert image.shape == (64, 64, 3) and image.any(), "rendered a blank image"
renderer.close()
ctx.free()
"""

_INSTALL_HINT = (
    "Install an OpenGL backend: on Debian/Ubuntu `apt-get install libegl1 libgl1-mesa-dri` "
    "for EGL or `apt-get install libosmesa6` for OSMesa, then set MUJOCO_GL=egl or "
    "MUJOCO_GL=osmesa (MUJOCO_GL=glfw needs a display)."
)


class RendererUnavailable(RuntimeError):
    """No MuJoCo OpenGL backend could render in this environment."""


def ensure_gl() -> str:
    """Select a working ``MUJOCO_GL`` backend and return its name.

    If ``MUJOCO_GL`` is set, only that value is tested; otherwise "egl", then
    "osmesa", then "glfw" (only when ``DISPLAY`` is set). Raises
    :class:`RendererUnavailable` listing each backend tried with its last error line.
    """
    requested = os.environ.get("MUJOCO_GL")
    cached = os.environ.get(CACHE_VAR)
    if cached and requested in (None, cached):
        os.environ["MUJOCO_GL"] = cached
        return cached
    if requested is None and "mujoco" in sys.modules:
        warnings.warn("mujoco was imported before ensure_gl(); it may use another GL backend.")
    if requested:
        candidates = [requested]
    else:
        candidates = ["egl", "osmesa"] + (["glfw"] if os.environ.get("DISPLAY") else [])
    errors = []
    for backend in candidates:
        error = _probe(backend)
        if error is None:
            os.environ["MUJOCO_GL"] = backend
            os.environ[CACHE_VAR] = backend
            return backend
        errors.append(f"  MUJOCO_GL={backend}: {error}")
    raise RendererUnavailable(
        "no working MuJoCo OpenGL backend; tried:\n" + "\n".join(errors) + "\n" + _INSTALL_HINT
    )


def _probe(backend: str) -> str | None:
    """Render once with ``backend`` in a subprocess; return None or the last error line."""
    env = {**os.environ, "MUJOCO_GL": backend}
    env.pop(CACHE_VAR, None)
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
            timeout=PROBE_TIMEOUT_S,
        )
    except subprocess.TimeoutExpired:
        return f"probe timed out after {PROBE_TIMEOUT_S} s"
    if proc.returncode == 0:
        return None
    lines = [line for line in (proc.stderr + proc.stdout).splitlines() if line.strip()]
    return lines[-1].strip() if lines else f"probe exited with code {proc.returncode}"


# --- clean GL teardown at interpreter exit -------------------------------------
# MuJoCo's and dm_control's EGL modules each register an atexit eglTerminate when
# they create their first context. If the display is terminated before an open
# dm_control context is freed, its __del__ prints EGLError tracebacks at exit.
# Envs register here right after creating their GL contexts; re-registering moves
# our hook to the end of the atexit list, and atexit runs hooks last-in first-out,
# so the envs are closed while the display is still alive.

_LIVE_ENVS: weakref.WeakSet = weakref.WeakSet()


def close_at_exit(env) -> None:
    """Close ``env`` at interpreter exit, before the GL libraries tear down."""
    _LIVE_ENVS.add(env)
    atexit.unregister(_close_live_envs)
    atexit.register(_close_live_envs)


def _close_live_envs() -> None:
    for env in list(_LIVE_ENVS):
        try:
            env.close()
        except Exception:  # noqa: BLE001 - best effort at exit
            pass
