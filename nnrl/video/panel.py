"""The explanation beside a video frame: the decision of one step as a sum of parts.

ReLU2 is linear between 0 and 2, so on a given state the network's outputs are an affine
function of its input: ``output_a = sum_i x_i * J_ia + rest_a``, where ``J`` is the product of
the kernels through the units active on that state (neither 0 nor capped) and ``rest``
gathers the biases and the constant outputs of the saturated units. :func:`decision_values`
computes each part ``x_i * J_ia``; :class:`ExplanationPanel` draws them with the inputs, the
hidden responses and the outputs (action probabilities, or a DQN's Q-values). In a
non-negative actor every factor of ``J`` is >= 0, so every part is: the decision is a sum of
parts, each only adding evidence for an action (the paper's Figure 2, animated).

With a ``reference`` (``nnrl.render --reference baseline``) the parts are measured against the
baseline instead, ``(x_i - b_i) J_ia`` (``nnrl.analysis.attribution.baseline_parts``), the
reading that deletion and insertion test (``nnrl.analysis.faithfulness``); the rest is then
the output at the baseline plus the change of linear piece. The panel's titles say which.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# One output of the acting network, by its kind (nnrl.runs.trained_run.OUTPUT_KINDS).
OUTPUT_NAMES = {"logits": "logit", "q_values": "Q-value", "advantages": "advantage"}
# tab:blue and tab:orange, as nnrl.analysis.plots; then the rest of tab10 for more actions.
ACTION_COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189))



def decision_values(params: dict, obs: np.ndarray, reference: float | None = None) -> dict[str, np.ndarray]:
  """What the panel shows of the network's decisions on states obs [T, inputs].

  Args:
    params: the acting network's params (an actor, or a DQN's Q-network: the same MLP).
    obs: observations [T, inputs].
    reference: None for the paper's parts (against 0), else the baseline (one value or one per
      input) that the parts are measured against.

  Returns:
    `nnrl.analysis.decomposition.layer_responses` (numpy; "output" [T, A] the logits or Q-values), and
    "parts" [T, inputs, A]: ``x_i * J_ia`` (or ``(x_i - b_i) J_ia``); "rest" [T, A]: the output
    less its parts (biases and saturated units, or the output at the baseline and the change
    of piece; see the module docstring).
  """
  from nnrl.analysis.attribution import baseline_parts
  from nnrl.analysis.decomposition import decompose, layer_responses
  from nnrl.networks import ACTOR_LAYERS
  responses = {k: np.asarray(v, np.float64) for k, v in layer_responses(params, obs).items()}
  params64 = {name: {k: np.asarray(v, np.float64) for k, v in params[name].items()} for name in ACTOR_LAYERS}
  split = (decompose(params64, responses["observation"], xp=np) if reference is None
           else baseline_parts(params64, responses["observation"], np.asarray(reference, np.float64), xp=np))
  responses.update(parts=split["parts"], rest=responses[ACTOR_LAYERS[-1]] - split["parts"].sum(axis=1))
  return responses


def _reference_text(reference) -> str:
  """A baseline for a label: "0.5", or "(0.5, 0.5, 0.4, 0.5)" when the inputs differ."""
  values = np.ravel(np.asarray(reference, np.float64))
  return f"{values[0]:g}" if np.all(values == values[0]) else "(" + ", ".join(f"{v:g}" for v in values) + ")"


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
  (bars, 0..1); each hidden layer's response (cells, viridis over 0..2 as nnrl.analysis.plots); the
  parts of each output per input and the rest (bars per action, one scale for the whole
  video so that frames compare); the outputs. What does not change between frames (names,
  titles, bar tracks) is drawn once.

  Args:
    height, width: the panel's size in pixels; the layout is designed at 360 x 480 and scaled.
    observation_names, action_names: the labels.
    hidden_sizes: the width of each hidden layer.
    outputs: the kind of the outputs (``nnrl.runs.trained_run.OUTPUT_KINDS``): "logits"
      (an actor: bars show the softmax of its logits, the probabilities, 0..1), or
      "q_values" (a DQN: the outputs are Q-values, bars over the video's range of them), or
      "advantages" (a dueling DQN's non-negative stream A(s, a): Q = V + A - mean A, so its
      order is the Q-values' order; drawn as Q-values are).
    title: the first line, e.g. "asga, seed 1".
    reference: the baseline the parts are measured against (`decision_values`), for the
      labels; None: the paper's parts, against 0.
  """

  DESIGN_HEIGHT, DESIGN_WIDTH = 360, 480

  def __init__(self, height: int, width: int, observation_names: Sequence[str],
               action_names: Sequence[str], hidden_sizes: Sequence[int],
               outputs: str = "logits", title: str = "", reference: float | None = None):
    from PIL import Image, ImageDraw
    if outputs not in OUTPUT_NAMES:
      raise ValueError(f"outputs must be one of {', '.join(map(repr, OUTPUT_NAMES))}, got {outputs!r}")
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
    output_name = OUTPUT_NAMES[outputs]
    self._sections = []  # (y, title)
    y = 48
    self._sections.append((y, "inputs (normalised; 0.5 = centred, still, upright)"))
    self._input_rows = [y + 16 + 16 * i for i in range(len(self.observation_names))]
    y = self._input_rows[-1] + 22
    self._sections.append((y, "hidden responses (ReLU2, 0 to 2)"))
    self._hidden_rows = [y + 16 + 22 * k for k in range(len(self.hidden_sizes))]
    y = self._hidden_rows[-1] + 30
    self._sections.append((y, f"parts of each {output_name}: input x weight path" if reference is None
                           else f"parts of each {output_name}: (input - {_reference_text(reference)}) x weight path"))
    self._part_y = y
    self._part_rows = [y + 16 + 15 * i for i in range(len(self.observation_names) + 1)]
    y = self._part_rows[-1] + 22
    self._sections.append((y, "action probabilities (softmax of the logits)" if outputs == "logits"
                           else "advantages (only their difference counts; bars: the video's range)"
                           if outputs == "advantages" else "Q-values (the greedy action has the largest)"))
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
    rest = "rest: biases, saturated units" if reference is None else "rest: output at baseline, piece change"
    for row_y, name in zip(self._part_rows, self.observation_names + [rest]):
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
    if self.outputs == "logits":
      low, high = 0.0, 1.0
    elif self.outputs == "advantages":  # their level is free: bars over the video's range show the difference
      low, high = float(outputs.min()), float(outputs.max())
    else:
      low, high = min(0.0, float(outputs.min())), float(outputs.max())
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
    shown = step_values["probabilities"] if self.outputs == "logits" else output
    low, high = self._output_range
    for a, (row_y, name) in enumerate(zip(self._output_rows, self.action_names)):
      fraction = float(np.clip((shown[a] - low) / (high - low), 0, 1))
      draw.rectangle(self._box(self._track[0], row_y + 2, self._track[0] + span * fraction, row_y + 11),
                     fill=ACTION_COLOURS[a % len(ACTION_COLOURS)])
      chosen = a == action
      label = ("> " if chosen else "   ") + name
      label += f" (logit {output[a]:.2f})" if self.outputs == "logits" else ""
      draw.text(self._xy(self._label_x, row_y), label, font=self._bold[10] if chosen else self._fonts[10],
                fill=(0, 0, 0))
      symbol = {"logits": "", "q_values": "Q ", "advantages": "A "}[self.outputs]
      number = f"{symbol}{shown[a]:.2f}" if self.outputs == "logits" else f"{symbol}{shown[a]:.3f}"
      draw.text(self._xy(self._value_x, row_y), number, font=self._bold[10] if chosen else self._fonts[10],
                fill=(0, 0, 0))
    return np.asarray(image)
