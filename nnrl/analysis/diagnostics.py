"""Why a run learns or does not: three measurements of an episodic PPO run folder.

Written for the question of issue 21 (why Algorithm 1, read literally, trains nothing here),
and usable on any ``episodic-ppo`` run (``python -m nnrl.diagnose RUN``):

* **The first update's gradients** (:func:`first_update_gradients`). Each run's initial
  actor and critic, rebuilt from its seed exactly as ``nnrl.train`` starts them, and the first
  training episode it then collects; per actor layer, the norm of the gradient of the PPO
  actor loss over that whole episode, the norm of the layer's parameters, and the relative
  size of one step of the run's own actor optimiser on that gradient (clipping, SGD or Adam,
  the projection: ``|theta' - theta| / |theta|``); the clipping's factor is reported too. An
  Exp(100) actor's weights are about 0.01, so a step of a given size moves it relatively more
  than a Kaiming actor's. (Training takes its steps on minibatches; this is one step on the
  whole first episode, the same for every method.)
* **When the policy becomes deterministic** (:func:`first_episode_at_or_above`): the first
  training episode whose mean probability of the chosen action reaches 0.95
  (``metrics/<method>.csv``). After it, the sampled episodes explore almost nothing.
* **Hidden units that carry nothing** (:func:`constant_unit_shares`): the share of hidden
  units of the trained actor whose ReLU2 response is the same on every visited state (greedy
  rollouts): never firing (0 everywhere) or always saturated (2 everywhere, the cap). With
  non-negative inputs and weights no unit can be negative before the ReLU, so a
  non-negative actor's units cannot die at 0 unless their inputs are all 0, but they can
  saturate.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from nnrl.agents import HParams, make_agent
from nnrl.agents.ppo import actor_loss
from nnrl.analysis.decomposition import layer_responses
from nnrl.analysis.defaults import CHOSEN_THRESHOLD
from nnrl.analysis.explain import greedy_rollout_states
from nnrl.architecture import HIDDEN_LAYERS
from nnrl.methods import METHODS
from nnrl.networks import ACTOR_LAYERS, RELU_CAP
from nnrl.runs.metrics import read_episode_column
from nnrl.runs.trained_run import TrainedRun
from nnrl.settings.config import config_from_json, make_plan


def _norm(tree) -> jax.Array:
  return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree.leaves(tree)))


def first_update_gradients(run: TrainedRun, method: str) -> dict[str, np.ndarray]:
  """Per run of ``method``: its first episode's actor gradient, per layer (module docstring).

  Returns:
    {"episode_length": [R], "grad_norm/<layer>": [R], "param_norm/<layer>": [R],
    "relative_step/<layer>": [R] (the norm of the layer's change in one step of the run's
    actor optimiser on that gradient, over the norm of its parameters),
    "clip_factor": [R] (the factor the global-norm clipping applies to the whole gradient, 1
    when it does not clip or the run has no clipping)}.

  Raises:
    ValueError: the run's agent is not ``episodic-ppo``.
  """
  plan = make_plan(config_from_json(run.config, os.path.join(run.path, "config.json")))
  if plan.agent != "episodic-ppo":
    raise ValueError(f"{run.path}: the first update's gradients are measured for episodic-ppo runs, not {plan.agent}")
  agent = make_agent(plan.agent_config, run.make_env(), METHODS[method])
  keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray([seed for _, seed in plan.run_labels()]))
  hparams = jax.vmap(HParams.create, in_axes=(0, None, None))(
      jnp.asarray([lr for lr, _ in plan.run_labels()]), plan.critic_lr, plan.exponential_rate)
  cfg = plan.agent_config

  def one(key, hp):
    state = agent.init(key, hp)
    _, rollout_key, _ = jax.random.split(state.key, 3)  # as EpisodicPPO.update splits it
    episode = agent.rollout(state.actor_params, rollout_key, jnp.bool_(True))
    advantages, _ = agent.advantages(state.critic_params, episode)
    mask = (jnp.arange(cfg.episode_length) < episode.length).astype(jnp.float32)
    grads = jax.grad(lambda p: actor_loss(agent.network, p, episode.obs, episode.action, episode.log_prob,
                                          advantages, cfg.clip_eps, cfg.entropy_coef, mask)[0])(state.actor_params)
    total = _norm(grads)
    clip = jnp.where((cfg.max_grad_norm > 0) & (total >= cfg.max_grad_norm), cfg.max_grad_norm / total, 1.0)
    updates, _ = agent.actor_tx.update(grads, state.actor_opt_state, state.actor_params)
    stepped = optax.apply_updates(state.actor_params, updates)
    out = {"episode_length": episode.length, "clip_factor": clip}
    for layer in ACTOR_LAYERS:
      g, p = _norm(grads[layer]), _norm(state.actor_params[layer])
      moved = _norm(jax.tree.map(jnp.subtract, stepped[layer], state.actor_params[layer]))
      out.update({f"grad_norm/{layer}": g, f"param_norm/{layer}": p, f"relative_step/{layer}": moved / p})
    return out

  return {k: np.asarray(v) for k, v in jax.jit(jax.vmap(one))(keys, hparams).items()}


def first_episode_at_or_above(chosen_prob: np.ndarray, threshold: float = CHOSEN_THRESHOLD) -> int | None:
  """The index of the first episode whose chosen-action probability is >= threshold, or None."""
  above = np.flatnonzero(np.asarray(chosen_prob) >= threshold)
  return int(above[0]) if len(above) else None


def chosen_probabilities(run_dir: str, method: str) -> list[np.ndarray]:
  """Per run, the mean chosen-action probability of every training episode (metrics/<method>.csv)."""
  return read_episode_column(run_dir, method, "chosen_prob")


def constant_unit_shares(actor_params: dict[str, Any], states: jax.Array, alive: jax.Array) -> dict[str, float]:
  """Of one actor's hidden units, the shares constant over the visited states.

  Args:
    actor_params: one actor (no run axis).
    states: observations [N, 4]; alive: [N], 1 where the state was visited.

  Returns:
    {"never_fire": share of units at 0 on every visited state, "always_saturated": share at
    the cap on every visited state}; over both hidden layers' units together.
  """
  responses = layer_responses(actor_params, states)
  visited = np.asarray(alive) > 0
  never = saturated = units = 0
  for layer in HIDDEN_LAYERS:
    h = np.asarray(responses[layer])[visited]
    never += int(np.sum(np.all(h <= 0.0, axis=0)))
    saturated += int(np.sum(np.all(h >= RELU_CAP, axis=0)))
    units += h.shape[1]
  return {"never_fire": never / units, "always_saturated": saturated / units}


def trained_unit_shares(run: TrainedRun, method: str, episodes: int = 16, key: int = 0) -> list[dict[str, float]]:
  """:func:`constant_unit_shares` of every run's trained actor, on its own greedy rollouts."""
  actors, _ = run.acting_params(method)
  actors = jax.tree.map(jnp.asarray, actors)
  env = run.make_env()
  max_steps = run.env_config().episode_length
  # Every run's rollouts in one compiled program (one per run would compile each time).
  obs, alive = jax.jit(jax.vmap(lambda actor: greedy_rollout_states(env, actor, jax.random.PRNGKey(key), episodes,
                                                                    max_steps)))(actors)
  shares = []
  for index in range(obs.shape[0]):
    actor = jax.tree.map(lambda x: x[index], actors)
    shares.append(constant_unit_shares(actor, obs[index].reshape(-1, obs.shape[-1]), alive[index].reshape(-1)))
  return shares


def diagnose_run(run_dir: str, methods=None, threshold: float = CHOSEN_THRESHOLD) -> dict[str, dict]:
  """Every measurement of the module docstring for each method of a run: {method: {...}}.

  Per method: the medians over runs of the first update's per-layer numbers; the first
  episode reaching ``threshold`` per run (None: never), how many runs reached it, and the
  median over runs of the mean chosen-action probability of the last 100 episodes; the mean
  shares of constant hidden units of the trained actors.
  """
  run = TrainedRun.open(run_dir)
  out = {}
  for method in run.check_methods(methods):
    gradients = first_update_gradients(run, method)
    chosen = chosen_probabilities(run_dir, method)
    crossings = [first_episode_at_or_above(p, threshold) for p in chosen]
    shares = trained_unit_shares(run, method)
    out[method] = {
        "first_update": {k: float(np.median(v)) for k, v in gradients.items()},
        "first_deterministic_episode": crossings,
        "runs_deterministic": sum(c is not None for c in crossings),
        # Whether it stays so: the chosen-action probability over the last 100 episodes.
        "final_chosen": float(np.median([np.mean(p[-100:]) for p in chosen if len(p)])),
        "never_fire": float(np.mean([s["never_fire"] for s in shares])),
        "always_saturated": float(np.mean([s["always_saturated"] for s in shares])),
    }
  return out
