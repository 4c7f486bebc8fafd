"""The scene of a video frame: headless OpenGL for MuJoCo's renderer, or a matplotlib drawing.

:func:`gl_backend` finds an OpenGL backend that renders without a display (EGL, then
OSMesa) and makes it current for ``mujoco.Renderer`` (``WheeledCartPole.render`` draws with
it); where none works, :class:`CartPoleSketch` draws the same state with matplotlib, and one
line on stderr says so. :func:`scene_frames` picks between them.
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
  scene is then drawn with matplotlib (:class:`CartPoleSketch`).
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


# -- the scene without OpenGL ------------------------------------------------------------------

class CartPoleSketch:
  """A side view of the cart-pole drawn by matplotlib from the state: the scene without OpenGL.

  The cart, its wheels, the pole at its angle, the track and its limits, in a view that
  follows the cart as `WheeledCartPole.tracking_camera` does. One figure is drawn for all
  frames, its artists moved.
  """

  VIEW_WIDTH = 1.8  # metres of track in view, as the tracking camera

  def __init__(self, env, height: int, width: int):
    import mujoco
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Polygon, Rectangle
    from nnrl.envs import wheeled_cartpole as wc

    model = env.mj_model
    ident = lambda kind, name: mujoco.mj_name2id(model, kind, name)
    self._cart = int(model.jnt_qposadr[ident(mujoco.mjtObj.mjOBJ_JOINT, wc.CART_JOINT)])
    self._pole = int(model.jnt_qposadr[ident(mujoco.mjtObj.mjOBJ_JOINT, wc.POLE_JOINT)])
    chassis, pole = ident(mujoco.mjtObj.mjOBJ_GEOM, "chassis"), ident(mujoco.mjtObj.mjOBJ_GEOM, "pole")
    # The shipped models' sizes; a custom MJCF without these geoms gets them too.
    self._half_length, half_height = model.geom_size[chassis, [0, 2]] if chassis >= 0 else (0.1, 0.025)
    self._pole_length = 2 * model.geom_size[pole, 2] if pole >= 0 else 1.0
    cart_body, pole_body = (ident(mujoco.mjtObj.mjOBJ_BODY, name) for name in ("cart", "pole"))
    # The cart's origin is on the wheel axles; the pole's hinge is above it.
    self._axle = model.body_pos[cart_body, 2] if cart_body >= 0 else wc.WHEEL_RADIUS
    self._hinge = self._axle + (model.body_pos[pole_body, 2] if pole_body >= 0 else 0.03)
    self._wheel_offsets = (-0.06, 0.06)

    self._figure = Figure(figsize=(width / 100, height / 100), dpi=100, facecolor="#dde3ea")
    self._canvas = FigureCanvasAgg(self._figure)
    ax = self._axes = self._figure.add_axes((0, 0, 1, 1))
    ax.set_facecolor("#dde3ea")
    ax.axis("off")
    self._view_height = self.VIEW_WIDTH * height / width
    ax.set_ylim(-0.25 * self._view_height, 0.75 * self._view_height)
    ax.add_patch(Rectangle((-10, -10), 20, 10, color="#b5b5b5"))  # the floor
    ax.add_patch(Rectangle((-wc.MAX_CART_POSITION, -0.012), 2 * wc.MAX_CART_POSITION, 0.012, color="#4d4d52"))
    for side in (-1, 1):
      ax.add_patch(Rectangle((side * wc.MAX_CART_POSITION - 0.008, 0), 0.016, 0.16, color="#d91a1a"))
    self._body = ax.add_patch(Rectangle((0, 0), 2 * self._half_length, 2 * half_height, color="#3366cc"))
    self._half_height = half_height
    self._wheels = [ax.add_patch(Circle((0, 0), wc.WHEEL_RADIUS, color="#555a66")) for _ in self._wheel_offsets]
    self._pole_patch = ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, color="#e6801a"))
    self._tip = ax.add_patch(Circle((0, 0), 0.012, color="#e61a1a"))
    ax.text(0.02, 0.97, "matplotlib drawing (no OpenGL)", transform=ax.transAxes, fontsize=7,
            color="0.35", va="top")

  def frame(self, qpos: np.ndarray) -> np.ndarray:
    """One state's drawing, uint8 [height, width, 3]."""
    x, angle = float(qpos[self._cart]), float(qpos[self._pole])
    self._axes.set_xlim(x - self.VIEW_WIDTH / 2, x + self.VIEW_WIDTH / 2)
    self._body.set_xy((x - self._half_length, self._axle - self._half_height))
    for wheel, offset in zip(self._wheels, self._wheel_offsets):
      wheel.set_center((x + offset, self._axle))
    # A positive angle leans the tip toward +x (the env's convention).
    along = np.array([np.sin(angle), np.cos(angle)])
    across = np.array([along[1], -along[0]]) * 0.01
    base = np.array([x, self._hinge])
    tip = base + self._pole_length * along
    self._pole_patch.set_xy([base - across, base + across, tip + across, tip - across])
    self._tip.set_center(tip)
    self._canvas.draw()
    return np.asarray(self._canvas.buffer_rgba())[..., :3].copy()


def scene_frames(env, qpos: np.ndarray, height: int, width: int) -> list[np.ndarray]:
  """The scene of every state qpos [T, nq]: MuJoCo's renderer, or the matplotlib sketch.

  Returns:
    T frames, uint8 [height, width, 3].
  """
  if gl_backend() is not None:
    return env.render(qpos, height, width)
  sketch = CartPoleSketch(env, height, width)
  return [sketch.frame(q) for q in qpos]
