"""Distillation from a teacher actor (issue 31): the losses by hand, the projection, the command line."""

import dataclasses
import concurrent.futures
import functools
import json
import os
import shutil

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from hypothesis import given, settings, strategies as st

from cli_helpers import run_command, snapshot
from nnrl.agents.distillation import (Distillation, Teacher, greedy_agreement, logits_and_hidden, pkt_loss, policy_kl,
                                      student_actor_loss)
from nnrl.agents.optimizers import init_with_rate, make_optimizer
from nnrl.methods import METHODS, init_actor
from nnrl.networks import Actor
from nnrl.runs import run_folder
from nnrl.settings.presets import PRESETS

VECTORISED = PRESETS["vectorised"].config  # an agent config's values are a preset's

ACTOR = Actor()
TINY_PAPER = ["--seeds", "2", "--episodes", "6", "--updates-per-chunk", "3", "--eval-episodes", "4",
              "--no-progress", "--no-explain", "--no-render", "--cpu-devices", "1"]


def _pkt_by_hand(teacher, student):
  """Passalis and Tefas's loss written out: cosine kernel in [0, 1], p(j | i) over j != i, KL per anchor, mean."""
  def conditional(x):
    n = len(x)
    k = np.array([[0.5 * (x[i] @ x[j] / (np.linalg.norm(x[i]) * np.linalg.norm(x[j])) + 1.0) for j in range(n)]
                  for i in range(n)])
    return np.array([[k[i, j] / sum(k[i, m] for m in range(n) if m != i) if j != i else 0.0 for j in range(n)]
                     for i in range(n)])
  q, p = conditional(np.asarray(teacher, float)), conditional(np.asarray(student, float))
  n = len(q)
  return np.mean([sum(q[i, j] * np.log(q[i, j] / p[i, j]) for j in range(n) if j != i) for i in range(n)])


def test_pkt_loss_on_two_three_sample_minibatches_by_hand():
  teacher = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], np.float32)
  student = np.array([[1.0, 2.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 3.0]], np.float32)
  # By hand, teacher: cosines (1, 2) 0, (1, 3) (2, 3) 1/sqrt(2): K = 0.5, 0.8536, 0.8536; so
  # q(.|1) = q(.|2) = (0.3694, 0.6306) and q(.|3) = (0.5, 0.5). Student: cos(1, 2) = 1/sqrt(5), the
  # others 0: K = 0.7236, 0.5, 0.5; p(.|1) = p(.|2) = (0.5914, 0.4086), p(.|3) = (0.5, 0.5).
  q12 = np.array([0.5, 0.5 * (1 + 1 / np.sqrt(2))])
  q12 /= q12.sum()
  p12 = np.array([0.5 * (1 + 1 / np.sqrt(5)), 0.5])
  p12 /= p12.sum()
  expected = (2 * np.sum(q12 * np.log(q12 / p12)) + 0.0) / 3
  np.testing.assert_allclose(_pkt_by_hand(teacher, student), expected, rtol=1e-12)
  np.testing.assert_allclose(pkt_loss(jnp.asarray(teacher), jnp.asarray(student)), expected, rtol=1e-5)
  assert expected > 0.05  # the pair is far from matching: a loss that ignored its inputs would fail


def test_pkt_is_zero_for_the_same_similarities_and_ignores_padding_and_scale():
  x = jax.random.uniform(jax.random.PRNGKey(0), (6, 10))
  y = jax.random.uniform(jax.random.PRNGKey(1), (6, 10))
  assert float(pkt_loss(x, 3.0 * x)) == pytest.approx(0.0, abs=1e-7)  # cosine: a rescaled layer is the same layer
  mask = jnp.array([1.0, 1.0, 1.0, 1.0, 0.0, 0.0])
  np.testing.assert_allclose(pkt_loss(x, y, mask), pkt_loss(x[:4], y[:4]), rtol=1e-6)
  np.testing.assert_allclose(pkt_loss(x[:4], y[:4]), _pkt_by_hand(x[:4], y[:4]), rtol=1e-4)


def test_policy_kl_by_hand_and_zero_when_the_student_is_the_teacher():
  teacher, student = jnp.array([[0.0, np.log(3.0)]]), jnp.array([[0.0, 0.0]])
  # teacher (1/4, 3/4), student (1/2, 1/2): 1/4 log(1/2) + 3/4 log(3/2).
  np.testing.assert_allclose(policy_kl(teacher, student), 0.25 * np.log(0.5) + 0.75 * np.log(1.5), rtol=1e-6)
  params = ACTOR.init(jax.random.PRNGKey(2), jnp.zeros(4))["params"]
  other = ACTOR.init(jax.random.PRNGKey(3), jnp.zeros(4))["params"]
  obs = jax.random.uniform(jax.random.PRNGKey(4), (8, 4))
  zeros = jnp.zeros(8)
  teacher = Teacher(params, jnp.float32(1.0), jnp.float32(1.0))
  loss = lambda p: student_actor_loss(ACTOR, p, obs, zeros.astype(jnp.int32), zeros, zeros, 0.2,
                                      setup=Distillation(pure=True), teacher=teacher, scale=jnp.float32(1.0))
  same, (_, _, output, pkt) = loss(params)
  assert (float(output), float(pkt), float(same)) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
  differs, (_, _, output, pkt) = loss(other)
  assert output > 1e-4 and pkt > 1e-4 and float(differs) == pytest.approx(float(output + pkt), rel=1e-6)


def _toy_teacher():
  """An unconstrained actor whose greedy action is 1 exactly when the third input exceeds 0.5."""
  params = jax.tree.map(jnp.zeros_like, ACTOR.init(jax.random.PRNGKey(0), jnp.zeros(4))["params"])
  params["hidden_0"]["kernel"] = params["hidden_0"]["kernel"].at[2, 0].set(1.0)
  params["hidden_1"]["kernel"] = params["hidden_1"]["kernel"].at[0, 0].set(1.0)
  params["output"]["kernel"] = params["output"]["kernel"].at[0].set(jnp.array([-8.0, 8.0]))
  params["output"]["bias"] = jnp.array([4.0, -4.0])
  return params


def test_distillation_alone_teaches_a_non_negative_student_the_teachers_greedy_actions():
  teacher = Teacher(_toy_teacher(), jnp.float32(1.0), jnp.float32(0.0))
  student = init_actor(METHODS["asga"], jax.random.PRNGKey(1), 4, 2, 10.0)
  tx = make_optimizer("adam", 0.5, METHODS["asga"].projection)
  opt_state = init_with_rate(tx, student, 0.01)
  held_out = jax.random.uniform(jax.random.PRNGKey(2), (2000, 4))
  ones = jnp.ones(2000)
  before = greedy_agreement(ACTOR, student, teacher.params, held_out, ones)

  @jax.jit
  def step(params, opt_state, key):
    obs = jax.random.uniform(key, (64, 4))
    zeros = jnp.zeros(64)
    grads, _ = jax.grad(student_actor_loss, argnums=1, has_aux=True)(
        ACTOR, params, obs, zeros.astype(jnp.int32), zeros, zeros, 0.2, setup=Distillation(pure=True),
        teacher=teacher, scale=jnp.float32(1.0))
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state

  for key in jax.random.split(jax.random.PRNGKey(3), 1500):
    student, opt_state = step(student, opt_state, key)
  after = greedy_agreement(ACTOR, student, teacher.params, held_out, ones)
  assert min(float(x.min()) for x in jax.tree.leaves(student)) >= 0.0
  assert after >= 0.95, (before, after)
  assert before < 0.9  # it learned this: the exponential start does not agree already


@functools.lru_cache(maxsize=None)
def _distillation_step(method, optimizer, pure):
  """A jitted step of the chain the agents build (nnrl.agents.optimizers.make_optimizer), the
  method's projection last, on the distillation loss; the learning rate is traced."""
  tx = make_optimizer(optimizer, 0.5, METHODS[method].projection)

  @jax.jit
  def step(student, opt_state, teacher, obs, action, advantage):
    grads, _ = jax.grad(student_actor_loss, argnums=1, has_aux=True)(
        ACTOR, student, obs, action, jnp.full(action.shape, -0.7), advantage, 0.2, setup=Distillation(pure=pure),
        teacher=teacher, scale=jnp.float32(1.0))
    updates, opt_state = tx.update(grads, opt_state, student)
    return optax.apply_updates(student, updates), opt_state

  return tx, step


@pytest.mark.parametrize("method", ["asga", "csga-kaiming", "csga-xavier"])
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), lr=st.floats(1e-3, 30.0), pure=st.booleans(),
       optimizer=st.sampled_from(["sgd", "adam"]))
def test_a_distillation_step_keeps_the_student_non_negative(method, seed, lr, pure, optimizer):
  keys = jax.random.split(jax.random.PRNGKey(seed), 4)
  student = init_actor(METHODS[method], keys[0], 4, 2, 10.0)
  teacher = Teacher(ACTOR.init(keys[1], jnp.zeros(4))["params"], jnp.float32(1.0), jnp.float32(2.0))
  obs = jax.random.uniform(keys[2], (8, 4))
  action = jax.random.bernoulli(keys[3], 0.5, (8,)).astype(jnp.int32)
  advantage = jax.random.normal(keys[3], (8,))
  tx, step = _distillation_step(method, optimizer, pure)
  opt_state = init_with_rate(tx, student, lr)
  moved = False
  for _ in range(3):
    new, opt_state = step(student, opt_state, teacher, obs, action, advantage)
    assert all(bool(jnp.all(x >= 0)) for x in jax.tree.leaves(new)), (method, seed, lr)
    moved |= any(bool(jnp.any(a != b)) for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(student)))
    student = new
  assert moved  # the teacher's gradient reached the student: the property was tested on real steps


def test_logits_and_hidden_is_the_actors_forward_pass():
  params = ACTOR.init(jax.random.PRNGKey(5), jnp.zeros(4))["params"]
  obs = jax.random.uniform(jax.random.PRNGKey(6), (5, 4))
  logits, hidden = logits_and_hidden(ACTOR, params, obs, "hidden_0")
  np.testing.assert_array_equal(logits, ACTOR.apply({"params": params}, obs))
  expected = np.clip(np.asarray(obs) @ np.asarray(params["hidden_0"]["kernel"]) + np.asarray(params["hidden_0"]["bias"]),
                     0.0, 2.0)
  np.testing.assert_allclose(hidden, expected, rtol=1e-5, atol=1e-6)


# -- the command line -------------------------------------------------------------------------
def _fake_run(path, methods, observation_range="unit", finished=True, params=None):
  """A folder shaped as nnrl.train writes one, with only what the teacher's reader looks at."""
  os.makedirs(os.path.join(path, "results"))
  config = {"format": run_folder.FORMAT, "methods": methods, "seeds": 2, "first_seed": 0,
            "plan": {"env": {"model": "rolling", "observation_range": observation_range, "episode_length": 195}}}
  with open(os.path.join(path, "config.json"), "w") as f:
    json.dump(config, f)
  if finished:
    for method in methods:
      with open(run_folder.results_path(path, method), "w") as f:
        json.dump({"evaluation": [1.0, 2.0]}, f)
  if params is not None:
    os.makedirs(os.path.join(path, "params"))
    with open(run_folder.params_path(path, methods[0]), "wb") as f:
      f.write(flax.serialization.msgpack_serialize(params))


def test_a_teacher_of_the_wrong_kind_or_bad_settings_are_one_line_exit_2_nothing_written(tmp_path):
  tmp = str(tmp_path)
  os.makedirs(os.path.join(tmp, "notes"))
  with open(os.path.join(tmp, "notes", "notes.txt"), "w") as f:
    f.write("precious")
  _fake_run(os.path.join(tmp, "asga_only"), ["asga"])
  _fake_run(os.path.join(tmp, "training"), ["unconstrained"], finished=False)
  _fake_run(os.path.join(tmp, "symmetric"), ["unconstrained"], observation_range="symmetric")
  wide = {"actor": {name: {"kernel": np.zeros((2, 4, 10), np.float32), "bias": np.zeros((2, 10), np.float32)}
                    for name in ("hidden_0", "hidden_1", "output")}}
  _fake_run(os.path.join(tmp, "other_net"), ["unconstrained"], params=wide)
  out = os.path.join(tmp, "out")
  teach = lambda name, *extra: ["--teacher", os.path.join(tmp, name), "--distill-kl", "1", *extra]
  cases = [
      (teach("missing"), "config.json is missing"),
      (teach("notes"), "config.json is missing"),
      (teach("asga_only"), "has no 'unconstrained' method (it has asga)"),
      (teach("training"), "has not finished training 'unconstrained'"),
      (teach("symmetric"), "was trained on symmetric observations, this run uses unit ones"),
      (teach("other_net"), "is not this student's architecture"),
      (["--distill-kl", "1"], "--distill-kl needs --teacher"),
      (["--teacher", os.path.join(tmp, "symmetric")], "distils nothing"),
      (teach("symmetric", "--distill-pkt", "-1"), "--distill-pkt must be a finite number >= 0, got -1.0"),
      (teach("symmetric", "--pkt-layer", "output"), "--pkt-layer 'output' is not one of hidden_0, hidden_1"),
      (teach("symmetric", "--teacher-seed", "3"), "--teacher-seed '3' is not one of best, same"),
      (teach("symmetric", "--distill-states", "teacher"), "--distill-states teacher needs --distill-only"),
      (teach("symmetric", "--distill-only", "--distill-schedule", "linear"), "use constant"),
      (teach("symmetric", "--preset", "dqn"), "--teacher distils into a PPO actor"),
  ]
  before = snapshot(tmp)
  with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
    results = list(pool.map(lambda case: run_command(
        ["--methods", "dqn-asga" if "dqn" in case[0] else "asga", *TINY_PAPER, "--out", out, *case[0]], cwd=tmp,
        timeout=300), cases))
  for (args, message), result in zip(cases, results):
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, (args, result.stderr[-2000:])
    assert lines[0].startswith("nnrl.train: error: ") and message in lines[0], (args, lines)
  assert snapshot(tmp) == before


@pytest.fixture(scope="module")
def teacher_run(tmp_path_factory):
  out = str(tmp_path_factory.mktemp("teacher") / "run")
  result = run_command(["--methods", "unconstrained", *TINY_PAPER, "--out", out], cwd=os.path.dirname(out))
  assert result.returncode == 0, result.stderr[-3000:]
  return out


@pytest.mark.slow
def test_a_short_run_with_a_teacher_trains_a_non_negative_student_and_reports_agreement(teacher_run, tmp_path):
  out = str(tmp_path / "student")
  result = run_command(["--methods", "asga", "csga-kaiming", *TINY_PAPER, "--out", out, "--teacher", teacher_run,
                        "--teacher-seed", "same", "--distill-kl", "1", "--distill-pkt", "0.5",
                        "--distill-schedule", "linear"], cwd=str(tmp_path))
  assert result.returncode == 0, result.stderr[-3000:]
  with open(os.path.join(out, "config.json")) as f:
    config = json.load(f)
  assert (config["teacher"], config["distill_kl"], config["teacher_seed"]) == (teacher_run, 1.0, "same")
  assert config["plan"]["teacher"]["runs"] == [0, 1]
  teacher_actor = run_folder.load_params(teacher_run, "unconstrained")["actor"]
  for method in ("asga", "csga-kaiming"):
    with open(run_folder.results_path(out, method)) as f:
      results = json.load(f)
    assert results["min_actor_param"] >= 0.0
    for key in ("agreement_student_states", "agreement_teacher_states"):
      shares = results["distillation"][key]
      assert len(shares) == 2 and all(0.0 <= s <= 1.0 for s in shares), results["distillation"]
    # The student is not its teacher: distillation moved it, it did not copy it.
    student = run_folder.load_params(out, method)["actor"]
    assert not np.allclose(student["output"]["kernel"], teacher_actor["output"]["kernel"])
  assert "greedy agreement with the teacher" in result.stderr


@pytest.mark.slow
@pytest.mark.parametrize("edit", ["add", "drop"])
def test_a_resumed_run_keeps_its_teacher_or_its_lack_of_one(teacher_run, tmp_path, edit):
  run = str(tmp_path / "run")
  shutil.copytree(teacher_run, run)
  path = os.path.join(run, "config.json")
  with open(path) as f:
    data = json.load(f)
  if edit == "add":  # a teacher written into a run that trained without one
    data.update(teacher=teacher_run, distill_kl=1.0)
  else:  # a teacher's settings taken out of a run that trained with one
    data["plan"]["distillation"] = {"teacher": teacher_run, "distill_kl": 1.0}
  with open(path, "w") as f:
    json.dump(data, f)
  before = snapshot(str(tmp_path))
  result = run_command(["--resume", run, "--no-progress"], cwd=str(tmp_path))
  lines = result.stderr.strip().splitlines()
  assert result.returncode == 2 and len(lines) == 1, result.stderr[-2000:]
  assert "distillation" in lines[0] and "a resumed run keeps what it trains" in lines[0], lines
  assert snapshot(str(tmp_path)) == before


@pytest.mark.slow
def test_pure_distillation_on_the_teachers_states_runs(teacher_run, tmp_path):
  out = str(tmp_path / "pure")
  result = run_command(["--methods", "asga", *TINY_PAPER, "--out", out, "--teacher", teacher_run, "--distill-kl", "1",
                        "--distill-only", "--distill-states", "teacher"], cwd=str(tmp_path))
  assert result.returncode == 0, result.stderr[-3000:]
  with open(run_folder.results_path(out, "asga")) as f:
    results = json.load(f)
  best = results["distillation"]["runs"]
  assert len(set(best)) == 1  # --teacher-seed best: one teacher for every student run
  assert results["min_actor_param"] >= 0.0


@pytest.mark.parametrize("states", ["student", pytest.param("teacher", marks=pytest.mark.slow)])
def test_the_vectorised_agent_distils_too(states):
  from nnrl.agents import HParams, make_vectorised_ppo
  from nnrl.envs import WheeledCartPole
  config = dataclasses.replace(VECTORISED, num_envs=4, rollout_length=16, minibatch_size=16, update_epochs=2,
                               episodes=20, updates_per_chunk=3)
  setup = Distillation(pure=states == "teacher", states=states, schedule="constant")
  agent = make_vectorised_ppo(config, WheeledCartPole(), METHODS["asga"], setup)
  teacher = Teacher(ACTOR.init(jax.random.PRNGKey(7), jnp.zeros(4))["params"], jnp.float32(1.0), jnp.float32(1.0))
  state = agent.init(jax.random.PRNGKey(0), HParams.create(0.1, 0.003), teacher)
  state, metrics = jax.jit(agent.run_chunk)(state)
  assert bool(metrics.applied.all()) and metrics.output_kl.shape == (3,) and bool(jnp.all(metrics.pkt > 0))
  assert all(bool(jnp.all(x >= 0)) for x in jax.tree.leaves(state.actor_params))
  # The teacher is data: it comes out of the chunk as it went in.
  assert all(bool(jnp.all(a == b)) for a, b in zip(jax.tree.leaves(state.teacher), jax.tree.leaves(teacher)))
