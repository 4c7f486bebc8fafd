"""What the agents share (nnrl.agents.base, nnrl.agents.actor_critic, nnrl.agents.configs).

* the non-finite guard (``apply_if_finite``): a hand-made non-finite update keeps the old
  state and records its index; a run that is not live, or already stopped, records nothing;
* the PPO settings' one ``validate``: a bad shared setting is refused with the same line by
  both PPO configs, and each config is recorded (config.json's ``agent_config``) with the keys,
  in the order, that run folders written before the shared base hold;
* the run status every state extends: a fresh state of every agent has the leaves (names,
  dtypes, shapes) that checkpoints written before the shared core hold
  (tests/golden/agent_states.json, written by nnrl at 6fb386d from ``CASES``), so they resume.
"""

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nnrl.agents import HParams, make_agent
from nnrl.agents.base import RunStatus, apply_if_finite, initial_status
from nnrl.agents.configs import DQNConfig, EpisodicPPOConfig, PPOConfig, VectorisedPPOConfig, recorded_before
from nnrl.methods import METHODS
from nnrl.settings.presets import PRESETS

# An agent config's values are a preset's.
PAPER, VECTORISED, DQN = (PRESETS["paper"].config, PRESETS["vectorised"].config, PRESETS["dqn"].config)
PRESET_OF = {EpisodicPPOConfig: PAPER, VectorisedPPOConfig: VECTORISED, DQNConfig: DQN}
NOT_VALUES = {EpisodicPPOConfig: {"episode_length": None, "actor_bias_init": None},
              VectorisedPPOConfig: {"episode_length": None, "actor_bias_init": None}, DQNConfig: {"episode_length": None}}
ADDED_SINCE = {EpisodicPPOConfig: {"actor_bias_init": None, "advantage": "gae"},
               VectorisedPPOConfig: {"actor_bias_init": None}, DQNConfig: {}}

@pytest.fixture(scope="module")
def env():
  from nnrl.envs import WheeledCartPole
  return WheeledCartPole()


STATES = os.path.join(os.path.dirname(__file__), "golden", "agent_states.json")
# The configs of tests/golden/agent_states.json's states (the method: asga, or dqn-asga for DQN).
CASES = {
    "episodic-ppo": dataclasses.replace(PAPER, episode_length=30, episodes=24, updates_per_chunk=6),
    "vectorised-ppo": dataclasses.replace(VECTORISED, num_envs=4, rollout_length=8, minibatch_size=8, episodes=10),
    "dqn": dataclasses.replace(DQN, num_envs=4, buffer_size=64, learning_starts=8, minibatch_size=8, episodes=10),
    "dqn-plain": dataclasses.replace(DQN, num_envs=4, buffer_size=64, learning_starts=8, minibatch_size=8, episodes=10,
                           dueling=False),
}
# config.json's agent_config keys, in the order nnrl wrote them before the shared PPO base.
RECORDED = {
    EpisodicPPOConfig: ["minibatch_size", "update_epochs", "actor_optimizer", "critic_optimizer", "gamma",
                        "gae_lambda", "clip_eps", "max_grad_norm", "entropy_coef", "normalize_advantages",
                        "episodes", "episode_length", "updates_per_chunk", "advantage", "actor_bias_init"],
    VectorisedPPOConfig: ["num_envs", "rollout_length", "minibatch_size", "update_epochs", "actor_optimizer",
                          "critic_optimizer", "gamma", "gae_lambda", "clip_eps", "max_grad_norm", "entropy_coef",
                          "normalize_advantages", "anneal_lr", "episodes", "episode_length", "updates_per_chunk",
                          "actor_bias_init"],
}


def _status(update: int, nonfinite_update: int) -> RunStatus:
  fresh = initial_status(HParams.create(1e-3, 1e-3), episodes=4)
  return RunStatus(**dict(fresh, update=jnp.int32(update), nonfinite_update=jnp.int32(nonfinite_update)))


OLD = {"w": jnp.array([1.0, 2.0]), "count": jnp.int32(3)}
NEW = {"w": jnp.array([1.5, 2.5]), "count": jnp.int32(4)}


def test_a_finite_update_of_a_live_run_is_applied():
  kept, applied, nonfinite = apply_if_finite(_status(7, -1), jnp.bool_(True), jnp.float32(0.5), NEW, OLD, NEW["w"])
  assert bool(applied) and int(nonfinite) == -1
  assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), kept, NEW))


@pytest.mark.parametrize("loss, w", [(jnp.nan, 1.5), (0.5, jnp.inf), (0.5, -jnp.inf), (jnp.inf, jnp.nan)])
def test_a_nonfinite_update_keeps_the_old_state_and_records_its_index(loss, w):
  new = dict(NEW, w=jnp.array([w, 2.5]))
  kept, applied, nonfinite = apply_if_finite(_status(7, -1), jnp.bool_(True), (jnp.float32(0.5), jnp.float32(loss)),
                                             new, OLD, new["w"])
  assert not bool(applied) and int(nonfinite) == 7
  assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), kept, OLD))


def test_only_the_params_named_are_checked():
  # An optimiser's state (here "count") is not checked: it follows the parameters.
  new = dict(NEW, count=jnp.float32(jnp.nan))
  _, applied, nonfinite = apply_if_finite(_status(7, -1), jnp.bool_(True), jnp.float32(0.5), new, OLD, new["w"])
  assert bool(applied) and int(nonfinite) == -1


@pytest.mark.parametrize("nonfinite_before", [-1, 2], ids=["finished", "stopped-before"])
def test_a_run_that_is_not_live_keeps_its_state_and_its_first_nonfinite_index(nonfinite_before):
  state = _status(7, nonfinite_before)
  # Not live: a run that has all its episodes (still active), or one that went non-finite at 2.
  live = jnp.bool_(False) if nonfinite_before < 0 else state.active
  kept, applied, nonfinite = apply_if_finite(state, live, jnp.float32(jnp.nan), NEW, OLD, NEW["w"])
  assert not bool(applied) and int(nonfinite) == nonfinite_before
  assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), kept, OLD))


def test_the_guard_is_one_select_per_leaf_under_vmap():
  # Runs side by side: one goes non-finite, the other is applied bitwise as it would be alone.
  states = jax.tree.map(lambda *x: jnp.stack(x), _status(5, -1), _status(5, -1))
  news = {"w": jnp.array([[1.5, 2.5], [jnp.nan, 2.5]]), "count": jnp.array([4, 4], jnp.int32)}
  olds = jax.tree.map(lambda x: jnp.stack([x, x]), OLD)
  kept, applied, nonfinite = jax.vmap(lambda s, n, o: apply_if_finite(s, s.active, jnp.float32(0.0), n, o, n["w"]))(
      states, news, olds)
  assert applied.tolist() == [True, False] and nonfinite.tolist() == [-1, 5]
  np.testing.assert_array_equal(kept["w"], [[1.5, 2.5], [1.0, 2.0]])


BAD_SHARED = [
    (dict(gamma=0.0), "gamma must be in (0, 1] and gae-lambda in [0, 1], got 0.0, 0.95"),
    (dict(gae_lambda=1.5), "gamma must be in (0, 1] and gae-lambda in [0, 1], got 0.99, 1.5"),
    (dict(clip_eps=0.0), "clip-eps must be > 0, got 0.0"),
    (dict(max_grad_norm=float("nan")), "max-grad-norm must be >= 0 (0: no clipping), got nan"),
    (dict(actor_optimizer="rmsprop"), "actor-optimizer 'rmsprop' is not one of sgd, adam"),
    (dict(critic_optimizer="lion"), "critic-optimizer 'lion' is not one of sgd, adam"),
    (dict(actor_bias_init=-0.1), "actor-bias-init must be a number >= 0 (every actor bias starts at it), got -0.1"),
    (dict(update_epochs=0), "update-epochs must be a positive integer, got 0"),
    (dict(episodes=0), "episodes must be a positive integer, got 0"),
    (dict(updates_per_chunk=2.5), "updates-per-chunk must be a positive integer, got 2.5"),
]


@pytest.mark.parametrize("bad, said", BAD_SHARED, ids=[next(iter(b)) for b, _ in BAD_SHARED])
def test_both_ppo_configs_refuse_a_bad_shared_setting_with_the_same_line(bad, said):
  for config_class in (EpisodicPPOConfig, VectorisedPPOConfig):
    with pytest.raises(ValueError) as refused:
      dataclasses.replace(PRESET_OF[config_class], **bad).validate()
    assert str(refused.value) == said, config_class
    assert "\n" not in str(refused.value)


def test_each_ppo_config_still_checks_its_own_settings():
  with pytest.raises(ValueError, match="minibatch-size 40 is larger than an episode can be"):
    dataclasses.replace(PAPER, minibatch_size=40, episode_length=30).validate()
  with pytest.raises(ValueError, match="advantage 'td' is not one of gae, mc"):
    dataclasses.replace(PAPER, advantage="td").validate()
  with pytest.raises(ValueError, match="num-envs must be a positive integer"):
    dataclasses.replace(VECTORISED, num_envs=0).validate()
  with pytest.raises(ValueError, match="does not divide the batch"):
    dataclasses.replace(VECTORISED, num_envs=3, rollout_length=3, minibatch_size=2).validate()
  PAPER.validate()
  VECTORISED.validate()


@pytest.mark.parametrize("config_class", list(RECORDED))
def test_a_ppo_config_is_recorded_as_before(config_class):
  assert issubclass(config_class, PPOConfig) and config_class.family == "ppo"
  config = PRESET_OF[config_class]
  assert list(dataclasses.asdict(config)) == RECORDED[config_class]
  assert [f.name for f in dataclasses.fields(config_class)] == RECORDED[config_class]
  changed = dataclasses.replace(config, gamma=0.9)
  assert changed.gamma == 0.9 and changed != config and hash(config) == hash(dataclasses.replace(config))
  with pytest.raises(TypeError):
    config_class(8)  # by keyword only: the record's order is not __init__'s


@pytest.mark.parametrize("config_class", list(PRESET_OF))
def test_an_agent_config_has_no_values_of_its_own(config_class):
  # The presets write every value (nnrl.settings.presets); a config's only defaults are None,
  # each meaning "not a value": the env's time limit, the method's own actor biases.
  with pytest.raises(TypeError, match="missing .* required keyword-only argument"):
    config_class()
  defaults = {f.name: f.default for f in dataclasses.fields(config_class) if f.default is not dataclasses.MISSING}
  assert defaults == NOT_VALUES[config_class]
  # The fields added after run folders began recording the agent's settings say what older runs trained with.
  assert recorded_before(PRESET_OF[config_class]) == ADDED_SINCE[config_class]


@pytest.mark.parametrize("name", list(CASES))
def test_a_fresh_state_has_the_leaves_older_checkpoints_hold(name, env):
  with open(STATES) as f:
    recorded = json.load(f)["states"][name]
  config = CASES[name]
  agent = make_agent(config, env, METHODS["dqn-asga" if isinstance(config, DQNConfig) else "asga"])
  state = jax.eval_shape(agent.init, jax.random.PRNGKey(0), HParams.create(1e-3, 1e-3))
  assert isinstance(state, RunStatus)
  leaves = jax.tree_util.tree_flatten_with_path(state)[0]
  # The env's own state is MuJoCo's to lay out; the rest is nnrl's.
  now = {jax.tree_util.keystr(p): [str(x.dtype), list(x.shape)] for p, x in leaves
         if not jax.tree_util.keystr(p).startswith(".env_state")}
  assert now == {path: [dtype, shape] for path, dtype, shape in recorded}
