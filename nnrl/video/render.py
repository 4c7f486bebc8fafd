"""Videos of trained agents, with the part-based explanation of every decision beside the scene.

``python -m nnrl.render runs/<name>`` (or :func:`render_run`, which the trainer calls) rolls
out greedy episodes of a run's trained agents with `nnrl.policy.rollout` and writes
``runs/<name>/videos/<method>_seed<k>.gif`` (``.mp4`` with ``--format mp4``). Every frame
holds, side by side:

* the scene, drawn by MuJoCo's own renderer (`WheeledCartPole.render`) from a camera that
  follows the cart, the track and its limits marked. Where no OpenGL backend works
  (``nnrl.video.scene.gl_backend``), a matplotlib drawing of the same state (the env's ``sketch``)
  takes its place, and one line on stderr says so;
* the decision taken there (``nnrl.video.panel.ExplanationPanel``): the normalised inputs, each hidden
  layer's ReLU2 response, every input's part of each action's output, the action
  probabilities (a DQN's Q-values), the step and the return so far.

The scene comes from ``nnrl.video.scene``, the explanation from ``nnrl.video.panel`` (which says how an
output is split into its parts). Encoding is a separate step (:func:`encode`): imageio, GIF
through Pillow (no ffmpeg needed) or mp4 through imageio-ffmpeg, whose wheel ships ffmpeg.

References:
  Kirtas et al., "Using Part-based Representations for Explainable Deep Reinforcement
  Learning", ECML PKDD 2023 (arXiv:2408.11455), Figure 2.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import time
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from nnrl.runs import run_folder
from nnrl.runs.trained_run import TrainedRun
from nnrl.video.panel import ExplanationPanel, decision_values
from nnrl.video.scene import exec_child, gl_backend, one_line, scene_frames

FORMATS = ("gif", "mp4")
DEFAULT_HEIGHT, DEFAULT_WIDTH = 360, 840
MAX_SIZE = 4096  # pixels: beyond this a frame is a mistake, not a video
MIN_HEIGHT, MIN_WIDTH = 120, 240  # below this the panel's text does not fit
SCENE_SHARE = 3 / 7  # of the frame's width: a square scene at the default 360 x 840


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
        with exec_child():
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
  outputs: str  # its kind, nnrl.runs.trained_run.OUTPUT_KINDS
  path: str


def plan_videos(run_dir: str, methods: Sequence[str] | None = None, seed: int | None = None,
                fmt: str = "gif", height: int = DEFAULT_HEIGHT, width: int = DEFAULT_WIDTH,
                episodes: int = 1, max_steps: int | None = None,
                out: str | None = None) -> tuple[TrainedRun, list[Video]]:
  """Checks a request and loads what it needs, writing nothing.

  ``out``: the folder the videos go to (default ``<run_dir>/videos``).

  Returns:
    (the run, the videos to write).

  Raises:
    ValueError (one line): not an nnrl run, an env not registered here, an unknown method or
      format, a seed the run does not have, no trained parameters, sizes out of range, a missing
      encoder.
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
  run = TrainedRun.open(run_dir)
  run.env_config()  # an env not registered in this process: refused before its parameters are read
  folder = os.path.join(run_dir, "videos") if out is None else out
  if not folder.strip():
    raise ValueError("--out is empty: give a folder")
  if os.path.lexists(folder) and not os.path.isdir(folder):
    raise ValueError(f"--out {folder!r} exists and is not a folder")
  wanted = run.check_methods(methods)
  if seed is not None and not (isinstance(seed, int) and seed >= 0):
    raise ValueError(f"--seed {seed}: must be a whole number >= 0")
  import jax
  videos = []
  for method in wanted:
    path = run.params_path(method)
    if not run.has_params(method):
      if methods:  # asked for by name: an error; among all of the run's: skipped
        raise ValueError(f"{run_dir!r} has no trained parameters for {method} ({path} is missing)")
      print(f"nnrl.render: warning: skipping {method}: no trained parameters ({path})", file=sys.stderr)
      continue
    acting, outputs = run.acting_params(method)
    num_runs = int(np.shape(jax.tree.leaves(acting)[0])[0])
    if seed is not None and seed >= num_runs:
      raise ValueError(f"--seed {seed}: {method} has seeds 0..{num_runs - 1}")
    chosen = run.best_seed(method, num_runs) if seed is None else seed
    params = jax.tree.map(lambda leaf: np.asarray(leaf[chosen]), acting)
    videos.append(Video(method, chosen, params, outputs, os.path.join(folder, f"{method}_seed{chosen}.{fmt}")))
  if not videos:
    raise ValueError(f"{run_dir!r} has no trained parameters (params/<method>.msgpack)")
  return run, videos


@functools.cache
def _rollout_fn(env, num_episodes: int, max_steps: int):
  """The greedy rollout, compiled once per env and size: every method's video shares it."""
  import jax
  from nnrl import policy
  from nnrl.compile_options import run_once_compiler_options
  from nnrl.networks import Actor
  network = Actor(num_actions=env.action_size)
  # One episode, run once: compiled unoptimised (nnrl.compile_options).
  return jax.jit(lambda params, key: policy.rollout(env, network, params, key, num_episodes, max_steps,
                                                    with_qpos=True), compiler_options=run_once_compiler_options())


def render_video(env, video: Video, *, fmt: str, height: int, width: int, episodes: int,
                 max_steps: int, observation_names: Sequence[str], action_names: Sequence[str],
                 key: int = 0, reference: float | None = None) -> dict[str, float]:
  """Rolls out one agent and writes its video; returns seconds per stage and the frame count.

  Each episode shows its steps up to its termination (or ``max_steps``). ``reference``: the
  baseline the panel's parts are measured against, None for the paper's parts (against 0).
  An env with observations in [-1, 1] is explained on (x + 1) / 2, as nnrl.explain reads it.
  ``observation_names``, ``action_names``: the panel's labels, the env's (``nnrl.settings.envs.EnvSpec``).
  """
  import jax  # JAX here, not at the top: nnrl.render checks its command line without it (issue 29)
  from nnrl.analysis.attribution import to_unit_range, unit_range_params
  from nnrl.networks import ACTOR_LAYERS
  timings = dict.fromkeys(("rollout", "scene", "panel", "encode"), 0.0)
  start = time.perf_counter()
  trajectory = jax.device_get(_rollout_fn(env, episodes, max_steps)(video.params, jax.random.PRNGKey(key)))
  timings["rollout"] = time.perf_counter() - start
  scene_width = max(1, round(width * SCENE_SHARE))
  hidden_sizes = [np.shape(video.params[name]["bias"])[0] for name in ACTOR_LAYERS[:-1]]
  panel = ExplanationPanel(height, width - scene_width, tuple(observation_names), tuple(action_names), hidden_sizes,
                           outputs=video.outputs, title=f"{video.method}, seed {video.seed}", reference=reference)
  explained, observations = video.params, np.asarray(trajectory.obs)
  if getattr(env, "observation_range", "unit") == "symmetric":  # the parts need inputs >= 0 (nnrl.analysis.attribution)
    explained, observations = unit_range_params(explained), to_unit_range(observations)
  frames = []
  for e in range(episodes):
    steps = int(np.asarray(trajectory.alive[e]).sum())  # alive is 1 up to the termination
    start = time.perf_counter()
    scene = scene_frames(env, np.asarray(trajectory.qpos[e, :steps]), height, scene_width)
    timings["scene"] += time.perf_counter() - start
    start = time.perf_counter()
    values = decision_values(explained, observations[e, :steps], reference)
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
               key: int = 0, reference: float | None = None, out: str | None = None) -> list[str]:
  """Writes ``<run_dir>/videos/<method>_seed<k>.<fmt>`` (or into ``out``) for each method; returns the paths.

  Takes no lock: the caller holds the run folder (the trainer, or ``python -m nnrl.render``).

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
    reference: the baseline the panel's parts are measured against; None (default): the
      paper's parts, against 0.
    out: the folder the videos go to; default ``<run_dir>/videos``.

  Raises:
    ValueError: a bad request (see `plan_videos`); nothing is written.
  """
  run, videos = plan_videos(run_dir, methods, seed, fmt, height, width, episodes, max_steps, out)
  return write_videos(run, videos, fmt=fmt, height=height, width=width, episodes=episodes,
                       max_steps=max_steps, env=env, key=key, reference=reference)


def write_videos(run: TrainedRun, videos: Sequence[Video], *, fmt: str, height: int,
                  width: int, episodes: int, max_steps: int | None, env, key: int,
                  reference: float | None = None) -> list[str]:
  """Renders the planned videos (`plan_videos`), one line on stderr each; returns the paths.

  A failure leaves the videos written before it, and no videos/ folder if there are none.
  """
  gl_backend()  # first: the env imports mujoco, which an invalid MUJOCO_GL stops at import
  episode_length = run.env_config().episode_length
  spec = run.env_spec()
  env = run.make_env() if env is None else env
  created = run_folder.make_folders(os.path.dirname(videos[0].path)) if videos else []
  written = []
  try:
    for video in videos:
      t = render_video(env, video, fmt=fmt, height=height, width=width, episodes=episodes,
                       max_steps=max_steps or episode_length, key=key, reference=reference,
                       observation_names=spec.observation_names, action_names=spec.action_names)
      written.append(video.path)
      per_frame = lambda stage: 1000 * t[stage] / max(t["frames"], 1)
      print(f"nnrl.render: wrote {video.path} ({t['frames']} frames; rollout {t['rollout']:.1f} s, "
            f"scene {per_frame('scene'):.1f} ms, panel {per_frame('panel'):.1f} ms, "
            f"encode {per_frame('encode'):.1f} ms per frame)", file=sys.stderr)
  finally:
    if not written:
      run_folder.remove_folders(created)  # nothing written: leave the run as it was
  return written
