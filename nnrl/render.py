"""Videos of trained agents, with the part-based explanation of every decision beside the scene.

``python -m nnrl.render runs/<name>`` (or :func:`render_run`, which the trainer calls) rolls
out greedy episodes of a run's trained agents with `nnrl.policy.rollout` and writes
``runs/<name>/videos/<method>_seed<k>.gif`` (``.mp4`` with ``--format mp4``). Every frame
holds, side by side:

* the scene, drawn by MuJoCo's own renderer (`WheeledCartPole.render`) from a camera that
  follows the cart, the track and its limits marked. Where no OpenGL backend works
  (:func:`gl_backend`), a matplotlib drawing of the same state (:class:`CartPoleSketch`)
  takes its place, and one line on stderr says so;
* the decision taken there (:class:`ExplanationPanel`): the normalised inputs, each hidden
  layer's ReLU2 response, every input's part of each action's output, the action
  probabilities (a DQN's Q-values), the step and the return so far.

The parts. ReLU2 is linear between 0 and 2, so on a given state the network's outputs are
an affine function of its input: ``output_a = sum_i x_i * J_ia + rest_a``, where ``J`` is
the product of the kernels through the units active on that state (neither 0 nor capped)
and ``rest`` gathers the biases and the constant outputs of the saturated units. The panel
draws each part ``x_i * J_ia`` (:func:`decision_values`). In a non-negative actor every
factor of ``J`` is >= 0, so every part is: the decision is a sum of parts, each only adding
evidence for an action (the paper's Figure 2, animated). A signed actor's parts cancel.

Encoding is a separate step (:func:`encode`): imageio, GIF through Pillow (no ffmpeg needed)
or mp4 through imageio-ffmpeg, whose wheel ships ffmpeg.

References:
  Kirtas et al., "Using Part-based Representations for Explainable Deep Reinforcement
  Learning", ECML PKDD 2023 (arXiv:2408.11455), Figure 2.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import json
import os
import subprocess
import sys
import time
import warnings
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from nnrl import run_folder

FORMATS = ("gif", "mp4")
DEFAULT_HEIGHT, DEFAULT_WIDTH = 360, 840
MAX_SIZE = 4096  # pixels: beyond this a frame is a mistake, not a video
MIN_HEIGHT, MIN_WIDTH = 120, 240  # below this the panel's text does not fit
SCENE_SHARE = 3 / 7  # of the frame's width: a square scene at the default 360 x 840
# Tried in this order when MUJOCO_GL is not set: both render without a display.
GL_BACKENDS = ("egl", "osmesa")
# MUJOCO_GL values mujoco 4.0 accepts on Linux; it refuses to import with any other.
_KNOWN_GL = ("egl", "osmesa", "glfw", "glx", "enable", "enabled", "on", "true", "1",
             "disable", "disabled", "off", "false", "0")
GL_PACKAGES = "libegl1 libopengl0 libgl1-mesa-dri (EGL) or libosmesa6 (OSMesa)"
# tab:blue and tab:orange, as nnrl.plots; then the rest of tab10 for more actions.
ACTION_COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189))


# -- OpenGL ---------------------------------------------------------------------------------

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
def _exec_child():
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
    with _exec_child():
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


# -- the decision -------------------------------------------------------------------------------

def decision_values(params: dict, obs: np.ndarray) -> dict[str, np.ndarray]:
  """What the panel shows of the network's decisions on states obs [T, inputs].

  Args:
    params: the acting network's params (an actor, or a DQN's Q-network: the same MLP).
    obs: observations [T, inputs].

  Returns:
    `nnrl.explain.layer_responses` (numpy; "output" [T, A] the logits or Q-values), and
    "parts" [T, inputs, A]: ``x_i * J_ia``; "rest" [T, A]: the output less its parts
    (biases and saturated units; see the module docstring).
  """
  from nnrl.explain import layer_responses
  from nnrl.networks import ACTOR_LAYERS, RELU_CAP
  responses = {k: np.asarray(v, np.float64) for k, v in layer_responses(params, obs).items()}
  jacobian = None  # [T, inputs, units] of the layer reached so far
  for name in ACTOR_LAYERS:
    kernel = np.asarray(params[name]["kernel"], np.float64)
    jacobian = kernel[None] if jacobian is None else jacobian @ kernel
    if name != ACTOR_LAYERS[-1]:
      # A unit passes on changes of its input only between ReLU2's flat ends, 0 and the cap.
      response = responses[name]
      jacobian = jacobian * ((response > 0) & (response < RELU_CAP))[:, None, :]
  parts = responses["observation"][:, :, None] * jacobian
  responses.update(parts=parts, rest=responses[ACTOR_LAYERS[-1]] - parts.sum(axis=1))
  return responses


def _font(size: int, bold: bool = False):
  """DejaVu Sans (matplotlib ships it) at ``size`` pixels; PIL's own font if it is missing."""
  from PIL import ImageFont
  try:
    from matplotlib import font_manager
    path = font_manager.findfont(font_manager.FontProperties(family="DejaVu Sans",
                                                             weight="bold" if bold else "normal"))
    # Basic layout: no text shaping needed for these labels, and it is twice as fast.
    return ImageFont.truetype(path, size, layout_engine=ImageFont.Layout.BASIC)
  except (ImportError, OSError):
    return ImageFont.load_default(size)


def _lut(name: str) -> np.ndarray:
  """A matplotlib colormap as 256 uint8 RGB rows."""
  from matplotlib import colormaps
  return (colormaps[name](np.linspace(0, 1, 256))[:, :3] * 255).astype(np.uint8)


class ExplanationPanel:
  """The decision of one step, drawn as an image beside the scene (PIL: about 2 ms a frame).

  Sections, top to bottom: the title with the step and the return so far; the inputs
  (bars, 0..1); each hidden layer's response (cells, viridis over 0..2 as nnrl.plots); the
  parts of each output per input and the rest (bars per action, one scale for the whole
  video so that frames compare); the outputs. What does not change between frames (names,
  titles, bar tracks) is drawn once.

  Args:
    height, width: the panel's size in pixels; the layout is designed at 360 x 480 and scaled.
    observation_names, action_names: the labels.
    hidden_sizes: the width of each hidden layer.
    outputs: "probabilities" (an actor: the softmax of its logits, bars 0..1) or
      "q_values" (a DQN: the outputs are Q-values, bars over the video's range of them).
    title: the first line, e.g. "asga, seed 1".
  """

  DESIGN_HEIGHT, DESIGN_WIDTH = 360, 480

  def __init__(self, height: int, width: int, observation_names: Sequence[str],
               action_names: Sequence[str], hidden_sizes: Sequence[int],
               outputs: str = "probabilities", title: str = ""):
    from PIL import Image, ImageDraw
    if outputs not in ("probabilities", "q_values"):
      raise ValueError(f"outputs must be 'probabilities' or 'q_values', got {outputs!r}")
    self.height, self.width, self.outputs, self.title = height, width, outputs, title
    self.observation_names, self.action_names = list(observation_names), list(action_names)
    self.hidden_sizes = list(hidden_sizes)
    self._sx, self._sy = width / self.DESIGN_WIDTH, height / self.DESIGN_HEIGHT
    scale = min(self._sx, self._sy)
    self._fonts = {size: _font(max(6, round(size * scale))) for size in (9, 10, 12)}
    self._bold = {size: _font(max(6, round(size * scale)), bold=True) for size in (10, 13)}
    self._viridis = _lut("viridis")
    self.set_scales(part_scale=1.0, output_range=(0.0, 1.0))

    # Layout in design units: label column, bar track, value column; rows top to bottom.
    self._label_x, self._track, self._value_x = 10, (150, 400), 406
    output_name = "logit" if outputs == "probabilities" else "Q-value"
    self._sections = []  # (y, title)
    y = 48
    self._sections.append((y, "inputs (normalised; 0.5 = centred, still, upright)"))
    self._input_rows = [y + 16 + 16 * i for i in range(len(self.observation_names))]
    y = self._input_rows[-1] + 22
    self._sections.append((y, "hidden responses (ReLU2, 0 to 2)"))
    self._hidden_rows = [y + 16 + 22 * k for k in range(len(self.hidden_sizes))]
    y = self._hidden_rows[-1] + 30
    self._sections.append((y, f"parts of each {output_name}: input x weight path"))
    self._part_y = y
    self._part_rows = [y + 16 + 15 * i for i in range(len(self.observation_names) + 1)]
    y = self._part_rows[-1] + 22
    self._sections.append((y, "action probabilities (softmax of the logits)" if outputs == "probabilities"
                           else "Q-values (the greedy action has the largest)"))
    self._output_rows = [y + 16 + 18 * a for a in range(len(self.action_names))]

    base = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(base)
    for section_y, text in self._sections:
      draw.text(self._xy(self._label_x, section_y), text, font=self._bold[10], fill=(40, 40, 40))
    legend_x = 330  # the action colours, beside the parts' title
    for a, name in enumerate(self.action_names):
      colour = ACTION_COLOURS[a % len(ACTION_COLOURS)]
      draw.rectangle(self._box(legend_x, self._part_y + 2, legend_x + 7, self._part_y + 9), fill=colour)
      draw.text(self._xy(legend_x + 10, self._part_y), name, font=self._fonts[9], fill=(60, 60, 60))
      legend_x += 20 + 6 * len(name)
    middle = (self._track[0] + self._track[1]) / 2
    for row_y, name in zip(self._input_rows, self.observation_names):
      draw.text(self._xy(self._label_x, row_y), name, font=self._fonts[10], fill=(0, 0, 0))
      draw.rectangle(self._box(self._track[0], row_y + 1, self._track[1], row_y + 11), outline=(200, 200, 200))
      draw.line(self._box(middle, row_y - 1, middle, row_y + 13), fill=(150, 150, 150))
    for k, row_y in enumerate(self._hidden_rows):
      draw.text(self._xy(self._label_x, row_y + 4), f"layer {k + 1}", font=self._fonts[10], fill=(0, 0, 0))
    for row_y, name in zip(self._part_rows, self.observation_names + ["rest: biases, saturated units"]):
      draw.text(self._xy(self._label_x, row_y), name, font=self._fonts[9], fill=(0, 0, 0))
    for row_y in self._output_rows:
      draw.rectangle(self._box(self._track[0], row_y + 1, self._track[1], row_y + 12), outline=(200, 200, 200))
    self._base = base

  def set_scales(self, part_scale: float, output_range: tuple[float, float]) -> None:
    """Fixes the bar scales: |parts| up to ``part_scale``; outputs over ``output_range``."""
    self._part_scale = float(part_scale) if part_scale > 0 else 1.0
    low, high = map(float, output_range)
    self._output_range = (low, high if high > low else low + 1.0)
    self._parts_signed = None

  def fit(self, values: dict[str, np.ndarray]) -> None:
    """Sets the scales from a whole video's `decision_values` (every leaf [T, ...])."""
    parts = np.concatenate([values["parts"].reshape(len(values["parts"]), -1), values["rest"]], axis=1)
    outputs = values["output"]
    low = min(0.0, float(outputs.min())) if self.outputs == "q_values" else 0.0
    high = float(outputs.max()) if self.outputs == "q_values" else 1.0
    self.set_scales(float(np.abs(parts).max()), (low, high))
    # Bars from a left axis when nothing is negative (a non-negative actor), else centred.
    self._parts_signed = bool((parts < 0).any())

  def _xy(self, x: float, y: float) -> tuple[int, int]:
    return round(x * self._sx), round(y * self._sy)

  def _box(self, x0, y0, x1, y1) -> tuple[int, int, int, int]:
    return (*self._xy(x0, y0), *self._xy(x1, y1))

  def draw(self, step_values: dict[str, np.ndarray], action: int, step: int, steps: int,
           episode_return: float, episode: str = "") -> np.ndarray:
    """The panel of one step, uint8 [height, width, 3].

    Args:
      step_values: `decision_values` of one state (the leaves without their T axis), with
        the hidden responses under their layer names, in order.
      action: the action taken; step, steps: this step (from 0) and the episode's length;
      episode_return: the return so far (this step's reward included); episode: e.g. "1/3".
    """
    from PIL import ImageDraw
    from nnrl.networks import ACTOR_LAYERS, RELU_CAP
    image = self._base.copy()
    draw = ImageDraw.Draw(image)
    draw.text(self._xy(10, 6), self.title, font=self._bold[13], fill=(0, 0, 0))
    line = f"step {step + 1} / {steps}    return {episode_return:g}" + (f"    episode {episode}" if episode else "")
    draw.text(self._xy(10, 24), line, font=self._fonts[12], fill=(0, 0, 0))

    span = self._track[1] - self._track[0]
    for row_y, value in zip(self._input_rows, step_values["observation"]):
      draw.rectangle(self._box(self._track[0], row_y + 2, self._track[0] + span * float(np.clip(value, 0, 1)),
                               row_y + 10), fill=(120, 120, 130))
      draw.text(self._xy(self._value_x, row_y), f"{value:.2f}", font=self._fonts[10], fill=(0, 0, 0))

    for row_y, layer in zip(self._hidden_rows, ACTOR_LAYERS[:-1]):
      response = step_values[layer]
      left, right = 60, 470
      cell = (right - left) / len(response)
      for j, value in enumerate(response):
        colour = self._viridis[int(np.clip(value / RELU_CAP, 0, 1) * 255)]
        x0 = left + j * cell
        draw.rectangle(self._box(x0, row_y, x0 + cell - 1, row_y + 19), fill=tuple(int(c) for c in colour))
        text = "0" if value == 0 else f"{value:.2f}"  # an exact 0 (a silent unit) stands out
        draw.text(self._xy(x0 + cell / 2, row_y + 10), text, font=self._fonts[9], anchor="mm",
                  fill=(255, 255, 255) if value < 0.55 * RELU_CAP else (0, 0, 0))

    signed = self._parts_signed if self._parts_signed is not None else bool(
        (step_values["parts"] < 0).any() or (step_values["rest"] < 0).any())
    axis = (self._track[0] + self._track[1]) / 2 if signed else self._track[0]
    reach = (span / 2 if signed else span) / self._part_scale
    rows = np.concatenate([step_values["parts"], step_values["rest"][None]], axis=0)  # [inputs + 1, A]
    bar = 10 / rows.shape[1]  # each action's bar shares the row's height
    for row_y, row in zip(self._part_rows, rows):
      for a, value in enumerate(row):
        top, colour = row_y + 1 + bar * a, ACTION_COLOURS[a % len(ACTION_COLOURS)]
        draw.rectangle(self._box(min(axis, axis + value * reach), top, max(axis, axis + value * reach),
                                 top + bar - 1), fill=colour)
        if len(row) <= 2:  # room for two numbers
          draw.text(self._xy(self._value_x + 34 * a, row_y), f"{value:.2f}", font=self._fonts[9], fill=colour)
    draw.line(self._box(axis, self._part_rows[0], axis, self._part_rows[-1] + 11), fill=(60, 60, 60))

    output = step_values["output"]
    shown = step_values["probabilities"] if self.outputs == "probabilities" else output
    low, high = self._output_range
    for a, (row_y, name) in enumerate(zip(self._output_rows, self.action_names)):
      fraction = float(np.clip((shown[a] - low) / (high - low), 0, 1))
      draw.rectangle(self._box(self._track[0], row_y + 2, self._track[0] + span * fraction, row_y + 11),
                     fill=ACTION_COLOURS[a % len(ACTION_COLOURS)])
      chosen = a == action
      label = ("> " if chosen else "   ") + name
      label += f" (logit {output[a]:.2f})" if self.outputs == "probabilities" else ""
      draw.text(self._xy(self._label_x, row_y), label, font=self._bold[10] if chosen else self._fonts[10],
                fill=(0, 0, 0))
      number = f"{shown[a]:.2f}" if self.outputs == "probabilities" else f"Q {shown[a]:.2f}"
      draw.text(self._xy(self._value_x, row_y), number, font=self._bold[10] if chosen else self._fonts[10],
                fill=(0, 0, 0))
    return np.asarray(image)


# -- encoding ------------------------------------------------------------------------------------

def _encoder_problem(fmt: str) -> str | None:
  """Why ``fmt`` cannot be written here (an unknown format, a missing package), or None."""
  if fmt not in FORMATS:
    return f"unknown format {fmt!r} (choose {' or '.join(FORMATS)})"
  try:
    import imageio  # noqa: F401
  except ImportError:
    return "writing videos needs imageio: pip install 'imageio>=2.34,<3'"
  if fmt == "mp4":
    try:
      import imageio_ffmpeg  # noqa: F401
    except ImportError:
      return "mp4 needs imageio-ffmpeg (its wheel ships ffmpeg): pip install imageio-ffmpeg, or use --format gif"
  return None


GIF_COLOURS = 255  # the 256th palette index is left free: the transparent one


def _shared_palette(frames: Sequence[np.ndarray]) -> tuple[np.ndarray, bytes]:
  """Frames as indices [T, H, W] into one palette of GIF_COLOURS (RGB bytes, 256 entries).

  One palette for the whole video, taken from a sample of its frames, instead of Pillow's
  palette per frame: unchanged pixels keep their index (so the frame differences stay
  small) and the encoding is five times faster. Not dithered: dithering noise changes.
  """
  from PIL import Image
  sample = np.concatenate(list(frames[:: max(1, len(frames) // 8)]), axis=0)
  palette = Image.fromarray(sample).quantize(GIF_COLOURS, method=Image.Quantize.MEDIANCUT,
                                             dither=Image.Dither.NONE)
  indices = np.stack([np.asarray(Image.fromarray(frame).quantize(palette=palette, dither=Image.Dither.NONE))
                      for frame in frames])
  return indices, bytes(palette.getpalette()[:3 * GIF_COLOURS]).ljust(768, b"\0")


def encode(path: str, frames: Sequence[np.ndarray], fmt: str, fps: float) -> None:
  """Writes frames (uint8 [H, W, 3] each) as a GIF or mp4, through a temporary file and a
  rename: a failed encoding leaves no file at ``path``."""
  import imageio.v3 as iio
  problem = _encoder_problem(fmt)
  if problem:
    raise ValueError(problem)
  tmp = path + run_folder.TMP_SUFFIX
  try:
    if fmt == "gif":
      indices, palette = _shared_palette(frames)
      # Delays are whole hundredths of a second: 32 ms frames play at 30 ms. optimize with a
      # transparent index: a frame stores only the pixels that changed (3 to 4 times smaller).
      iio.imwrite(tmp, indices, extension=".gif", plugin="pillow", mode="L", palette=palette,
                  transparency=GIF_COLOURS, optimize=True, disposal=1, duration=1000 / fps, loop=0)
    else:
      # yuv420p (what players expect) halves the chroma resolution: even sizes only.
      frames = [np.pad(f, ((0, f.shape[0] % 2), (0, f.shape[1] % 2), (0, 0)), mode="edge") for f in frames]
      try:
        with _exec_child():
          iio.imwrite(tmp, np.stack(frames), extension=".mp4", plugin="FFMPEG", fps=fps, codec="libx264",
                      pixelformat="yuv420p", macro_block_size=1, ffmpeg_log_level="error",
                      output_params=["-f", "mp4"])  # the temporary name has no .mp4 to go by
      except BrokenPipeError as error:  # ffmpeg quit; imageio appends what it said
        said = str(error).partition("FFMPEG STDERR OUTPUT:")[2]
        raise RuntimeError(f"ffmpeg failed: {one_line(said) or one_line(error)}") from None
    with open(tmp, "rb+") as f:
      os.fsync(f.fileno())  # on disk before the rename, as run_folder.write_atomic
    os.replace(tmp, path)
  except BaseException:
    with contextlib.suppress(OSError):
      os.remove(tmp)
    raise


# -- a run's videos --------------------------------------------------------------------------

class Video(NamedTuple):
  """One video to write: a method's agent of one seed (run index) and where it goes."""
  method: str
  seed: int
  params: dict  # the acting network's params of that seed (numpy, no run axis)
  outputs: str  # "probabilities" (an actor) or "q_values" (a DQN's Q-network)
  path: str


def best_seed(run_dir: str, method: str, num_runs: int) -> int:
  """The run with the best evaluation score in results/<method>.json; 0 if none has one."""
  try:
    with open(run_folder.results_path(run_dir, method)) as f:
      scores = json.load(f).get("evaluation") or []
  except (OSError, ValueError, AttributeError):
    scores = []
  scored = [(s, i) for i, s in enumerate(scores[:num_runs]) if isinstance(s, (int, float)) and np.isfinite(s)]
  return max(scored, key=lambda pair: (pair[0], -pair[1]))[1] if scored else 0


def plan_videos(run_dir: str, methods: Sequence[str] | None = None, seed: int | None = None,
                fmt: str = "gif", height: int = DEFAULT_HEIGHT, width: int = DEFAULT_WIDTH,
                episodes: int = 1, max_steps: int | None = None) -> tuple[dict, list[Video]]:
  """Checks a request and loads what it needs, writing nothing.

  Returns:
    (the run's config, the videos to write).

  Raises:
    ValueError (one line): not an nnrl run, an unknown method or format, a seed the run
      does not have, no trained parameters, sizes out of range, a missing encoder.
  """
  for name, value, low in (("height", height, MIN_HEIGHT), ("width", width, MIN_WIDTH)):
    if not (isinstance(value, int) and low <= value <= MAX_SIZE):
      raise ValueError(f"--{name} {value}: must be a whole number of pixels from {low} to {MAX_SIZE}")
  for name, value in (("episodes", episodes), ("max-steps", max_steps)):
    if value is not None and not (isinstance(value, int) and value > 0):
      raise ValueError(f"--{name} {value}: must be a whole number > 0")
  problem = _encoder_problem(fmt)
  if problem:
    raise ValueError(problem)
  try:
    config = run_folder.load_config(run_dir)
  except OSError as error:
    raise ValueError(str(error)) from None
  if not isinstance(config.get("methods"), list):
    raise ValueError(f"{run_dir!r} is not an nnrl run: config.json has no 'methods'")
  unknown = [m for m in (methods or []) if m not in config["methods"]]
  if unknown:
    raise ValueError(f"{run_dir!r} has no method {', '.join(unknown)} (it has {', '.join(config['methods'])})")
  if seed is not None and not (isinstance(seed, int) and seed >= 0):
    raise ValueError(f"--seed {seed}: must be a whole number >= 0")
  import jax
  wanted = list(methods) if methods else list(config["methods"])
  videos = []
  for method in wanted:
    path = run_folder.params_path(run_dir, method)
    if not os.path.isfile(path):
      if methods:  # asked for by name: an error; among all of the run's: skipped
        raise ValueError(f"{run_dir!r} has no trained parameters for {method} ({path} is missing)")
      print(f"nnrl.render: warning: skipping {method}: no trained parameters ({path})", file=sys.stderr)
      continue
    try:
      saved = run_folder.load_params(run_dir, method)
    except (OSError, ValueError) as error:
      raise ValueError(f"{path!r} cannot be read ({type(error).__name__}: {error})") from None
    acting = next((k for k in ("actor", "q") if isinstance(saved, dict) and k in saved), None)
    if acting is None:
      raise ValueError(f"{path!r} holds no acting network (no 'actor' or 'q' parameters)")
    num_runs = int(np.shape(jax.tree.leaves(saved[acting])[0])[0])
    if seed is not None and seed >= num_runs:
      raise ValueError(f"--seed {seed}: {method} has seeds 0..{num_runs - 1}")
    chosen = best_seed(run_dir, method, num_runs) if seed is None else seed
    params = jax.tree.map(lambda leaf: np.asarray(leaf[chosen]), saved[acting])
    name = f"{method}_seed{chosen}.{fmt}"
    videos.append(Video(method, chosen, params, "probabilities" if acting == "actor" else "q_values",
                        os.path.join(run_dir, "videos", name)))
  if not videos:
    raise ValueError(f"{run_dir!r} has no trained parameters (params/<method>.msgpack)")
  return config, videos


@functools.cache
def _rollout_fn(env, num_episodes: int, max_steps: int):
  """The greedy rollout, compiled once per env and size: every method's video shares it."""
  import jax
  from nnrl import policy
  from nnrl.networks import Actor
  network = Actor(num_actions=env.action_size)
  return jax.jit(lambda params, key: policy.rollout(env, network, params, key, num_episodes, max_steps,
                                                    with_qpos=True))


def render_video(env, video: Video, *, fmt: str, height: int, width: int, episodes: int,
                 max_steps: int, key: int = 0) -> dict[str, float]:
  """Rolls out one agent and writes its video; returns seconds per stage and the frame count.

  Each episode shows its steps up to its termination (or ``max_steps``).
  """
  import jax
  from nnrl.envs.wheeled_cartpole import ACTION_NAMES, OBSERVATION_NAMES
  from nnrl.networks import ACTOR_LAYERS
  timings = dict.fromkeys(("rollout", "scene", "panel", "encode"), 0.0)
  start = time.perf_counter()
  trajectory = jax.device_get(_rollout_fn(env, episodes, max_steps)(video.params, jax.random.PRNGKey(key)))
  timings["rollout"] = time.perf_counter() - start
  scene_width = max(1, round(width * SCENE_SHARE))
  hidden_sizes = [np.shape(video.params[name]["bias"])[0] for name in ACTOR_LAYERS[:-1]]
  panel = ExplanationPanel(height, width - scene_width, OBSERVATION_NAMES, ACTION_NAMES, hidden_sizes,
                           outputs=video.outputs, title=f"{video.method}, seed {video.seed}")
  frames = []
  for e in range(episodes):
    steps = int(np.asarray(trajectory.alive[e]).sum())  # alive is 1 up to the termination
    start = time.perf_counter()
    scene = scene_frames(env, np.asarray(trajectory.qpos[e, :steps]), height, scene_width)
    timings["scene"] += time.perf_counter() - start
    start = time.perf_counter()
    values = decision_values(video.params, np.asarray(trajectory.obs[e, :steps]))
    panel.fit(values)
    returns = np.cumsum(np.asarray(trajectory.reward[e, :steps]) * np.asarray(trajectory.alive[e, :steps]))
    for t in range(steps):
      right = panel.draw({k: v[t] for k, v in values.items()}, int(trajectory.action[e, t]), t, steps,
                         float(returns[t]), f"{e + 1}/{episodes}" if episodes > 1 else "")
      frames.append(np.concatenate([scene[t], right], axis=1))
    timings["panel"] += time.perf_counter() - start
  start = time.perf_counter()
  encode(video.path, frames, fmt, fps=1 / env.dt)
  timings["encode"] = time.perf_counter() - start
  timings["frames"] = len(frames)
  return timings


def render_run(run_dir: str, methods: Sequence[str] | None = None, seed: int | None = None,
               episodes: int = 1, fmt: str = "gif", height: int = DEFAULT_HEIGHT,
               width: int = DEFAULT_WIDTH, max_steps: int | None = None, *, env=None,
               key: int = 0) -> list[str]:
  """Writes ``<run_dir>/videos/<method>_seed<k>.<fmt>`` for each method; returns the paths.

  Takes no lock: the caller holds the run folder (the trainer, or :func:`main`).

  Args:
    run_dir: the run folder.
    methods: default every method of the run that has trained parameters.
    seed: the run index to show; default each method's best by evaluation
      (results/<method>.json "evaluation", failed runs skipped).
    episodes: greedy episodes per video, one after the other.
    fmt: "gif" or "mp4".
    height, width: the frame's size; the scene takes the left 3/7, the panel the rest.
    max_steps: steps per episode at most; default the run's episode length.
    env: the env to roll out in; default built from the run's config (as nnrl.explain).
    key: PRNG seed of the episodes' start states.

  Raises:
    ValueError: a bad request (see `plan_videos`); nothing is written.
  """
  config, videos = plan_videos(run_dir, methods, seed, fmt, height, width, episodes, max_steps)
  return _write_videos(run_dir, config, videos, fmt=fmt, height=height, width=width, episodes=episodes,
                       max_steps=max_steps, env=env, key=key)


def _write_videos(run_dir: str, config: dict, videos: Sequence[Video], *, fmt: str, height: int,
                  width: int, episodes: int, max_steps: int | None, env, key: int) -> list[str]:
  """Renders the planned videos (`plan_videos`), one line on stderr each; returns the paths.

  A failure leaves the videos written before it, and no videos/ folder if there are none.
  """
  gl_backend()  # first: the env imports mujoco, which an invalid MUJOCO_GL stops at import
  from nnrl.explain import rollout_settings
  env_kwargs, episode_length = rollout_settings(config)
  if env is None:
    from nnrl.envs.wheeled_cartpole import WheeledCartPole
    env = WheeledCartPole(**env_kwargs)
  created = run_folder.make_folders(os.path.join(run_dir, "videos"))
  written = []
  try:
    for video in videos:
      t = render_video(env, video, fmt=fmt, height=height, width=width, episodes=episodes,
                       max_steps=max_steps or episode_length, key=key)
      written.append(video.path)
      per_frame = lambda stage: 1000 * t[stage] / max(t["frames"], 1)
      print(f"nnrl.render: wrote {video.path} ({t['frames']} frames; rollout {t['rollout']:.1f} s, "
            f"scene {per_frame('scene'):.1f} ms, panel {per_frame('panel'):.1f} ms, "
            f"encode {per_frame('encode'):.1f} ms per frame)", file=sys.stderr)
  finally:
    if not written:
      run_folder.remove_folders(created)  # nothing written: leave the run as it was
  return written


# -- command line --------------------------------------------------------------------------------

class _Parser(argparse.ArgumentParser):
  """argparse, with a malformed command line reported as one line (exit code 2)."""

  def error(self, message):
    self.exit(2, f"nnrl.render: error: {message} (see python -m nnrl.render --help)\n")


def _whole(text: str) -> int:
  try:
    return int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None


def main(argv: Sequence[str] | None = None) -> int:
  parser = _Parser(prog="python -m nnrl.render",
                   description="Videos of an nnrl run's trained agents, the part-based explanation of "
                               "each decision beside the scene: RUN_DIR/videos/<method>_seed<k>.<format>.")
  parser.add_argument("run_dir", help="the run folder, e.g. runs/<name>")
  parser.add_argument("--method", "--methods", dest="methods", nargs="+", default=None,
                      help="methods to render (default: all with trained parameters)")
  parser.add_argument("--seed", type=_whole, default=None,
                      help="the seed (run index) to show (default: each method's best by evaluation)")
  parser.add_argument("--episodes", type=_whole, default=1, help="greedy episodes per video (default 1)")
  parser.add_argument("--max-steps", type=_whole, default=None,
                      help="steps per episode at most (default: the run's episode length)")
  parser.add_argument("--format", dest="fmt", default="gif",
                      help="gif (default; needs no ffmpeg) or mp4 (needs imageio-ffmpeg)")
  parser.add_argument("--height", type=_whole, default=DEFAULT_HEIGHT,
                      help=f"frame height in pixels (default {DEFAULT_HEIGHT})")
  parser.add_argument("--width", type=_whole, default=DEFAULT_WIDTH,
                      help=f"frame width in pixels (default {DEFAULT_WIDTH}); the scene takes the left 3/7")
  args = parser.parse_args(argv)

  def refuse(message: str, code: int = 2) -> int:
    print(f"nnrl.render: error: {message}", file=sys.stderr)
    return code

  if os.path.isdir(args.run_dir):
    try:
      run_folder.RunLock(args.run_dir).check_free()  # a run still training there: refuse at once
    except run_folder.FolderInUse as error:
      return refuse(str(error), 75)
  try:
    config, videos = plan_videos(args.run_dir, args.methods, args.seed, args.fmt, args.height, args.width,
                                 args.episodes, args.max_steps)
  except ValueError as error:
    return refuse(str(error))
  lock = run_folder.RunLock(args.run_dir)
  try:
    lock.acquire("nnrl.render")
  except run_folder.FolderInUse as error:
    return refuse(str(error), 75)
  except OSError as error:
    return refuse(f"{args.run_dir!r}: cannot write there ({error.strerror})", 74)
  try:
    written = _write_videos(args.run_dir, config, videos, fmt=args.fmt, height=args.height, width=args.width,
                            episodes=args.episodes, max_steps=args.max_steps, env=None, key=0)
  except KeyboardInterrupt:
    return refuse("interrupted; the videos written before are complete, the run is otherwise unchanged", 130)
  except OSError as error:
    return refuse(f"cannot write {error.filename or args.run_dir}: {one_line(error.strerror or error)}", 74)
  except Exception as error:  # a rendering failure: the run is intact; say what failed, in one line
    return refuse(f"rendering failed ({type(error).__name__}: {one_line(error)}); the run is unchanged", 1)
  finally:
    lock.release()
  print(f"nnrl.render: wrote {len(written)} video(s) to {os.path.join(args.run_dir, 'videos')}", file=sys.stderr)
  return 0


if __name__ == "__main__":
  sys.exit(main())
