"""Tests for the videos of trained agents (nnrl.render, WheeledCartPole.render)."""

import json
import os
import subprocess
import sys

import imageio.v3 as iio
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nnrl
from nnrl import render as render_cli
from nnrl.runs import run_folder
from nnrl.video import panel, render, scene
from nnrl.envs.wheeled_cartpole import ACTION_NAMES, OBSERVATION_NAMES, WheeledCartPole
from nnrl.runs.trained_run import TrainedRun
from nnrl.networks import Actor

SIZE = dict(height=120, width=280)  # the smallest frame: fast to render and to encode
STEPS = 8  # the pole cannot fall from a reset state in 8 steps (0.26 s): 8 frames an episode


def _actor(kernel_init, seed=0):
  keys = iter(jax.random.split(jax.random.key(seed), 3))
  shapes = {"hidden_0": (4, 10), "hidden_1": (10, 10), "output": (10, 2)}
  return {name: {"kernel": kernel_init(next(keys), shape), "bias": jnp.full(shape[1:], 0.01)}
          for name, shape in shapes.items()}


@pytest.fixture(scope="module")
def env():
  return WheeledCartPole()


@pytest.fixture(scope="module")
def fake_run(tmp_path_factory):
  """A run with two seeds of a non-negative "asga" and a signed "unconstrained" actor; its
  config also lists "csga-kaiming", whose parameters are missing."""
  run_dir = str(tmp_path_factory.mktemp("fake") / "run")
  os.makedirs(os.path.join(run_dir, "results"))
  config = {"format": run_folder.FORMAT, "methods": ["asga", "unconstrained", "csga-kaiming"], "seeds": 2,
            "plan": {"env": {"model": "rolling", "episode_length": 30}}}
  with open(os.path.join(run_dir, "config.json"), "w") as f:
    json.dump(config, f)
  inits = {"asga": nnrl.exponential(3.0), "unconstrained": jax.nn.initializers.lecun_normal()}
  for method, init in inits.items():
    stack = lambda trees: jax.tree.map(lambda *x: jnp.stack(x), *trees)
    critic = {"Dense_0": {"kernel": jnp.zeros((4, 1)), "bias": jnp.zeros(1)}}
    run_folder.save_params(run_dir, method, {"actor": stack([_actor(init, s) for s in range(2)]),
                                             "critic": stack([critic] * 2)})
    with open(run_folder.results_path(run_dir, method), "w") as f:
      json.dump({"evaluation": [None, 12.0] if method == "asga" else [7.0, 3.0]}, f)
  return run_dir


@pytest.fixture
def fresh_backend():
  """gl_backend decides once per process: let a test decide again, and forget its answer."""
  render.gl_backend.cache_clear()
  yield
  render.gl_backend.cache_clear()


def _snapshot(folder):
  """Every entry below ``folder`` with its size and modification time."""
  entries = {}
  for root, dirs, files in os.walk(folder):
    for name in dirs + files:
      path = os.path.join(root, name)
      entries[os.path.relpath(path, folder)] = (os.path.getsize(path), os.stat(path).st_mtime_ns)
  return entries


def _qpos(env, pole_angles, cart=0.0):
  qpos = np.tile(env.rest_qpos, (len(pole_angles), 1))
  qpos[:, env._cart_qpos], qpos[:, env._pole_qpos] = cart, pole_angles
  return qpos


def _assert_pole_leans_right(upright, leaning):
  """The frames differ, and in the top half (the pole's upper part) right of the middle: a
  positive angle leans the tip toward +x, which the camera shows to the right."""
  changed = np.any(upright != leaning, axis=-1)
  assert changed.sum() > 100, "the pole angle does not change the picture"
  rows, cols = np.nonzero(changed[: changed.shape[0] // 2])
  assert cols.mean() > changed.shape[1] / 2


def test_mujoco_frames_have_the_size_and_show_the_pole_angle(env):
  if render.gl_backend() is None:
    pytest.skip("no OpenGL backend here (the matplotlib drawing is tested below)")
  frames = env.render(_qpos(env, [0.0, 0.2]), height=96, width=128)
  assert [f.shape for f in frames] == [(96, 128, 3)] * 2 and frames[0].dtype == np.uint8
  _assert_pole_leans_right(*frames)
  # The camera follows the cart: the cart moved alone leaves the picture nearly the same.
  moved = env.render(_qpos(env, [0.0], cart=0.2), height=96, width=128)[0]
  assert np.mean(np.any(moved != frames[0], axis=-1)) < 0.2


def test_sketch_has_the_size_and_shows_the_pole_angle(env):
  sketch = env.sketch(100, 90)
  upright, leaning = (sketch.frame(q) for q in _qpos(env, [0.0, 0.2]))
  assert upright.shape == (100, 90, 3) and upright.dtype == np.uint8
  _assert_pole_leans_right(upright, leaning)


def test_no_gl_backend_falls_back_to_the_sketch_and_says_so_once(env, fresh_backend, monkeypatch, capsys):
  monkeypatch.setattr(scene, "_probe", lambda backend: f"{backend} forced to fail")
  monkeypatch.delenv("MUJOCO_GL", raising=False)
  frames = render.scene_frames(env, _qpos(env, [0.0, 0.1]), 60, 80)
  render.scene_frames(env, _qpos(env, [0.0]), 60, 80)
  err = capsys.readouterr().err
  assert err.count("\n") == 1 and "matplotlib" in err
  assert "egl: egl forced to fail; osmesa: osmesa forced to fail" in err
  np.testing.assert_array_equal(frames[1], env.sketch(60, 80).frame(_qpos(env, [0.1])[0]))


def test_an_invalid_mujoco_gl_is_no_backend(fresh_backend, monkeypatch, capsys):
  monkeypatch.setenv("MUJOCO_GL", "nonsense")
  assert render.gl_backend() is None
  assert "'nonsense' is not a backend" in capsys.readouterr().err


def test_parts_add_up_to_the_outputs_and_are_gradient_times_input():
  obs = jax.random.uniform(jax.random.key(1), (16, 4))
  # One compile for both actors: the Jacobians [T, A, 4] of the logits.
  apply = lambda params, x: Actor().apply({"params": params}, x)
  jacobians = jax.jit(lambda params, obs: jax.vmap(jax.jacobian(apply, argnums=1), (None, 0))(params, obs))
  for init, non_negative in ((nnrl.exponential(3.0), True), (jax.nn.initializers.lecun_normal(), False)):
    params = _actor(init, seed=2)
    values = panel.decision_values(params, np.asarray(obs))
    logits = np.asarray(Actor().apply({"params": params}, obs))
    np.testing.assert_allclose(values["output"], logits, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(values["parts"].sum(1) + values["rest"], logits, rtol=1e-5, atol=1e-5)
    gradient_times_input = obs[:, :, None] * np.swapaxes(jacobians(params, obs), 1, 2)  # [T, 4, A]
    np.testing.assert_allclose(values["parts"], gradient_times_input, rtol=1e-4, atol=1e-5)
    assert (values["parts"].min() >= 0) == non_negative


def test_parts_against_the_baseline_add_up_to_the_outputs_and_are_labelled():
  params = _actor(nnrl.exponential(3.0), seed=3)
  obs = np.asarray(jax.random.uniform(jax.random.key(2), (8, 4)))
  paper, against = panel.decision_values(params, obs), panel.decision_values(params, obs, reference=0.5)
  np.testing.assert_allclose(against["parts"].sum(1) + against["rest"], against["output"], rtol=1e-9, atol=1e-9)
  # The same weight paths (x's linear piece), measured from 0.5 instead of 0: x J - 0.5 J.
  np.testing.assert_allclose(against["parts"], paper["parts"] * (obs - 0.5)[:, :, None] / obs[:, :, None],
                             rtol=1e-9, atol=1e-12)
  drawer = panel.ExplanationPanel(150, 210, OBSERVATION_NAMES, ACTION_NAMES, [10, 10], title="t", reference=0.5)
  assert any("(input - 0.5)" in text for _, text in drawer._sections)
  drawer.fit(against)
  assert drawer.draw({k: v[0] for k, v in against.items()}, 0, 0, 1, 1.0).shape == (150, 210, 3)


@pytest.mark.parametrize("outputs", ["logits", "q_values", "advantages"])
def test_panel_has_the_size_and_shows_the_decision(outputs):
  params = _actor(nnrl.exponential(3.0))
  values = panel.decision_values(params, np.asarray([[0.5, 0.5, 0.8, 0.8], [0.5, 0.5, 0.2, 0.2]]))
  drawer = panel.ExplanationPanel(150, 210, OBSERVATION_NAMES, ACTION_NAMES, [10, 10], outputs=outputs, title="t")
  drawer.fit(values)
  first, second = (drawer.draw({k: v[t] for k, v in values.items()}, 0, t, 2, t + 1.0) for t in range(2))
  assert first.shape == (150, 210, 3) and first.dtype == np.uint8
  assert np.any(first != second)
  with pytest.raises(ValueError, match="outputs"):
    panel.ExplanationPanel(150, 210, OBSERVATION_NAMES, ACTION_NAMES, [10, 10], outputs="probabilities")


def test_best_seed_skips_failed_runs(tmp_path):
  run_dir = str(tmp_path)
  assert TrainedRun(run_dir, {"methods": ["asga"]}).best_seed("asga", 3) == 0  # no results: the first
  os.makedirs(tmp_path / "results")
  (tmp_path / "results" / "asga.json").write_text(json.dumps({"evaluation": [None, 80.0, 120.0, 195.0]}))
  assert TrainedRun(run_dir, {"methods": ["asga"]}).best_seed("asga", 3) == 2  # 195 belongs to a run the params do not have
  (tmp_path / "results" / "asga.json").write_text(json.dumps({"evaluation": [None, None]}))
  assert TrainedRun(run_dir, {"methods": ["asga"]}).best_seed("asga", 2) == 0


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # reading the mp4 back starts ffmpeg
def test_render_run_writes_videos_with_every_frame(fake_run, env):
  paths = render.render_run(fake_run, ["asga"], episodes=2, max_steps=STEPS, env=env, **SIZE)
  assert paths == [os.path.join(fake_run, "videos", "asga_seed1.gif")]  # seed 1: the better evaluation
  frames = iio.imread(paths[0], index=None)
  assert frames.shape == (2 * STEPS, SIZE["height"], SIZE["width"], 3)
  assert len({f.tobytes() for f in frames}) > 1
  pytest.importorskip("imageio_ffmpeg")
  # The same env and episode sizes: the compiled rollout is reused.
  paths = render.render_run(fake_run, ["unconstrained"], seed=1, fmt="mp4", episodes=2, max_steps=STEPS, env=env,
                            **SIZE)
  assert paths == [os.path.join(fake_run, "videos", "unconstrained_seed1.mp4")]
  assert iio.imread(paths[0], plugin="FFMPEG", index=None).shape == (2 * STEPS, SIZE["height"], SIZE["width"], 3)
  assert sorted(os.listdir(os.path.join(fake_run, "videos"))) == ["asga_seed1.gif", "unconstrained_seed1.mp4"]


def test_encode_failure_leaves_no_file(tmp_path, monkeypatch):
  def disk_full(uri, *args, **kwargs):
    with open(uri, "wb") as f:
      f.write(b"half a video")
    raise OSError(28, "No space left on device")
  monkeypatch.setattr(iio, "imwrite", disk_full)
  with pytest.raises(OSError, match="No space"):
    render.encode(str(tmp_path / "v.gif"), [np.zeros((4, 4, 3), np.uint8)] * 2, "gif", 30)
  assert os.listdir(tmp_path) == []


def test_plan_reads_a_dqn_q_network_and_writes_nothing(tmp_path):
  run_dir = str(tmp_path / "dqn")
  os.makedirs(run_dir)
  with open(os.path.join(run_dir, "config.json"), "w") as f:
    json.dump({"format": run_folder.FORMAT, "methods": ["dqn-asga"], "seeds": 1}, f)
  q = jax.tree.map(lambda x: x[None], _actor(nnrl.exponential(3.0)))
  run_folder.save_params(run_dir, "dqn-asga", {"q": q, "target": q})
  before = _snapshot(run_dir)
  _, videos = render.plan_videos(run_dir, fmt="gif")
  assert [(v.method, v.seed, v.outputs) for v in videos] == [("dqn-asga", 0, "q_values")]
  assert videos[0].path == os.path.join(run_dir, "videos", "dqn-asga_seed0.gif")
  assert _snapshot(run_dir) == before


def _cli(args, env=None, code=None):
  command = [sys.executable, "-m", "nnrl.render"] if code is None else [sys.executable, "-c", code]
  return subprocess.run(command + list(args), capture_output=True, text=True, timeout=120,
                        env=dict(os.environ, **(env or {})))


def test_cli_without_opengl_draws_the_sketch(fake_run):
  """The real command line with EGL forced to fail (PyOpenGL bound to another platform)."""
  done = _cli([fake_run, "--method", "unconstrained", "--seed", "0", "--max-steps", str(STEPS), "--height", "120",
               "--width", "280"], env={"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "nonexistent"})
  assert done.returncode == 0, done.stderr
  notes = [line for line in done.stderr.splitlines() if "OpenGL" in line]
  assert len(notes) == 1 and "matplotlib" in notes[0]
  frames = iio.imread(os.path.join(fake_run, "videos", "unconstrained_seed0.gif"), index=None)
  assert frames.shape == (STEPS, 120, 280, 3)


def test_cli_out_puts_the_videos_there_and_method_is_still_accepted(fake_run, tmp_path):
  out = tmp_path / "elsewhere" / "videos"
  before = _snapshot(fake_run)
  done = _cli([fake_run, "--method", "unconstrained", "--seed", "0", "--max-steps", "3", "--height", "120",
               "--width", "280", "--out", str(out)])
  assert done.returncode == 0, done.stderr
  assert os.listdir(out) == ["unconstrained_seed0.gif"] and f"to {out}" in done.stderr.splitlines()[-1]
  after = _snapshot(fake_run)
  after.pop(run_folder.LOCK_FILE, None)  # the lock the command held
  before.pop(run_folder.LOCK_FILE, None)
  assert after == before  # nothing written into the run


HIDE_FFMPEG = ("import runpy, sys; sys.modules['imageio_ffmpeg'] = None; sys.argv[0] = 'nnrl.render'; "
               "runpy.run_module('nnrl.render', run_name='__main__')")


@pytest.mark.parametrize("args, message, code", [
    (["{empty}"], "config.json is missing", None),
    (["{run}", "--method", "nope"], "has no method nope", None),
    (["{run}", "--method", "csga-kaiming"], "no trained parameters", None),
    (["{run}", "--seed", "2"], "has seeds 0..1", None),
    (["{run}", "--format", "avi"], "--format 'avi' is not one of gif, mp4", None),
    (["{run}", "--out", "{run}/config.json"], "exists and is not a folder", None),
    (["{run}", "--height", "0"], "--height 0", None),
    (["{run}", "--width", "-5"], "--width -5", None),
    (["{run}", "--format", "mp4"], "mp4 needs imageio-ffmpeg", HIDE_FFMPEG),
])
def test_cli_rejects_bad_input_and_writes_nothing(fake_run, tmp_path, args, message, code):
  empty = tmp_path / "not_a_run"
  empty.mkdir()
  before = _snapshot(fake_run), _snapshot(tmp_path)
  done = _cli([a.format(run=fake_run, empty=empty) for a in args], code=code)
  assert done.returncode == 2
  err = done.stderr.strip()
  assert err.startswith("nnrl.render: error:") and "\n" not in err and message in err, err
  assert (_snapshot(fake_run), _snapshot(tmp_path)) == before


def test_cli_rejects_more_bad_input_in_process(fake_run, tmp_path, capsys):
  before = _snapshot(fake_run)
  assert render_cli.main([str(tmp_path / "missing")]) == 2
  assert render_cli.main([fake_run, "--episodes", "0"]) == 2
  assert render_cli.main([fake_run, "--max-steps", "-1"]) == 2
  assert render_cli.main([fake_run, "--height", "100000"]) == 2
  assert render_cli.main([fake_run, "--height", "tall"]) == 2  # a malformed command line too: one line
  lines = capsys.readouterr().err.strip().splitlines()
  assert len(lines) == 5 and all(line.startswith("nnrl.render: error:") for line in lines)
  assert "must be a whole number" in lines[-1]
  assert _snapshot(fake_run) == before and not os.path.exists(tmp_path / "missing")


def test_cli_refuses_a_folder_in_use(fake_run, capsys):
  lock = run_folder.RunLock(fake_run).acquire("a test")
  try:
    assert render_cli.main([fake_run]) == 75
  finally:
    lock.release()
  assert "in use" in capsys.readouterr().err


def test_cli_rendering_failure_leaves_the_run_intact(tmp_path, fake_run, monkeypatch, capsys):
  run_dir = str(tmp_path / "run")
  os.makedirs(os.path.join(run_dir, "params"))
  for name in ("config.json", os.path.join("params", "asga.msgpack")):
    with open(os.path.join(fake_run, name), "rb") as src, open(os.path.join(run_dir, name), "wb") as dst:
      dst.write(src.read())
  before = _snapshot(run_dir)

  def fail(*args, **kwargs):
    raise RuntimeError("the GL context was lost\nand a second line")
  monkeypatch.setattr(render, "render_video", fail)
  assert render_cli.main([run_dir]) == 1
  err = capsys.readouterr().err.strip().splitlines()
  assert err[-1] == ("nnrl.render: error: rendering failed (RuntimeError: the GL context was lost); "
                     "the run is unchanged")
  after = _snapshot(run_dir)
  after.pop(run_folder.LOCK_FILE)  # the lock the command held (a trained run has one anyway)
  assert after == before
