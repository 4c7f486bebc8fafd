"""The scene of a video frame: headless OpenGL for MuJoCo's renderer, or a matplotlib drawing.

:func:`gl_backend` finds an OpenGL backend that renders without a display (EGL, then
OSMesa) and makes it current for ``mujoco.Renderer`` (``WheeledCartPole.render`` draws with
it); where none works, the env's ``sketch`` draws the same state with matplotlib (the
cart-pole's: ``nnrl.envs.cartpole_sketch``), and one line on stderr says so. :func:`scene_frames`
picks between them: the scene is the env's to draw, either way.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import os
import subprocess
import sys
import warnings

import numpy as np

# Tried in this order when MUJOCO_GL is not set: both render without a display.
GL_BACKENDS = ("egl", "osmesa")
# MUJOCO_GL values mujoco 4.0 accepts on Linux; it refuses to import with any other.
_KNOWN_GL = ("egl", "osmesa", "glfw", "glx", "enable", "enabled", "on", "true", "1",
             "disable", "disabled", "off", "false", "0")
GL_PACKAGES = "libegl1 libopengl0 libgl1-mesa-dri (EGL) or libosmesa6 (OSMesa)"


# A context made and a frame drawn: what rendering needs, in a process of its own, because a
# failing backend can leave PyOpenGL bound to it (or crash) in the process that tried it.
_PROBE = """
import mujoco
model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size="1"/></worldbody></mujoco>')
renderer = mujoco.Renderer(model, 16, 16)
renderer.update_scene(mujoco.MjData(model))
assert renderer.render().shape == (16, 16, 3)
renderer.close()
"""


@contextlib.contextmanager
def exec_child():
  """Starts child processes without JAX's warning that forking a multithreaded process may
  deadlock: these children exec a program at once and need none of JAX's threads."""
  with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
    yield


def one_line(text: object) -> str:
  """The first non-empty line of a message (libraries raise multi-line ones)."""
  return next((line.strip() for line in str(text).splitlines() if line.strip()), "")


def _probe(backend: str) -> str | None:
  """None if mujoco renders with ``MUJOCO_GL=backend`` in a fresh process, else why not."""
  env = dict(os.environ, MUJOCO_GL=backend)
  try:
    with exec_child():
      done = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=60)
  except (OSError, subprocess.TimeoutExpired) as error:
    return type(error).__name__
  if done.returncode == 0:
    return None
  lines = [line.strip() for line in done.stderr.splitlines() if line.strip()]
  return (lines[-1] if lines else f"exit code {done.returncode}")[:120]


def _activate(backend: str) -> None:
  """Makes this process's mujoco.Renderer use ``backend``.

  mujoco picks its GL context class from MUJOCO_GL once, when it is imported; a trainer
  imported it long before, with MUJOCO_GL unset (GLFW, which needs a display). Setting the
  variable serves a mujoco imported later; an imported one gets the class swapped.
  """
  os.environ["MUJOCO_GL"] = backend
  if "mujoco" not in sys.modules or backend not in GL_BACKENDS:
    return
  from mujoco.rendering.classic import gl_context
  current = getattr(getattr(gl_context, "GLContext", None), "__module__", "")
  if current != f"mujoco.{backend}":
    gl_context.GLContext = importlib.import_module(f"mujoco.{backend}").GLContext


def _renders_here() -> str | None:
  """None if a renderer works in this process too, else why not (say, PyOpenGL was bound to
  another platform before the backend was chosen)."""
  import mujoco
  try:
    renderer = mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 16, 16)
  except Exception as error:  # whatever the GL stack raises: the sketch will do
    return f"in this process: {type(error).__name__}: {one_line(error)}"[:160]
  renderer.close()
  return None


@functools.cache
def gl_backend() -> str | None:
  """The OpenGL backend mujoco renders with here, made current; None if none works.

  MUJOCO_GL, if set, is the only one tried; otherwise EGL, then OSMesa, each probed in a
  subprocess (about a second, once per process). None prints one line on stderr: the
  scene is then drawn with matplotlib (the env's ``sketch``).
  """
  requested = os.environ.get("MUJOCO_GL", "").strip().lower()
  if requested and requested not in _KNOWN_GL:
    reasons = [f"MUJOCO_GL={requested!r} is not a backend mujoco knows"]
    if "mujoco" not in sys.modules:
      os.environ["MUJOCO_GL"] = "disable"  # mujoco would refuse to import, physics and all
  else:
    reasons = []
    for backend in (requested,) if requested else GL_BACKENDS:
      reason = _probe(backend)
      if reason is None:
        _activate(backend)
        reason = _renders_here()
        if reason is None:
          return backend
      reasons.append(f"{backend}: {reason}")
  print(f"nnrl.render: no OpenGL backend works here ({'; '.join(reasons)}); drawing the scene with "
        f"matplotlib instead (install {GL_PACKAGES} for MuJoCo's renderer)", file=sys.stderr)
  return None


def scene_frames(env, qpos: np.ndarray, height: int, width: int) -> list[np.ndarray]:
  """The scene of every state qpos [T, nq]: MuJoCo's renderer, or the matplotlib sketch.

  Returns:
    T frames, uint8 [height, width, 3].
  """
  if gl_backend() is not None:
    return env.render(qpos, height, width)
  sketch = env.sketch(height, width)  # the env's own drawing of a state (the cart-pole's: nnrl.envs.cartpole_sketch)
  return [sketch.frame(q) for q in qpos]
