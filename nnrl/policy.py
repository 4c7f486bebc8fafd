"""The greedy policy of a trained agent, and the one rollout every consumer of it shares.

Evaluation (the paper's "evaluation" column), the explanation (the states a policy visits),
and rendering (the physics states to draw) all call :func:`rollout` with the agent's acting
network, as Brax's ``make_inference_fn`` and ``acting.py`` serve every consumer: the greedy
action is the argmax of the network's outputs (an actor's logits, a DQN's Q-values).

Each episode starts from a fresh random start (the env's reset perturbation); an episode's
return is the reward gathered before its first termination, capped at the time limit.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class Trajectory(NamedTuple):
  """Greedy episodes, time second ([N, T, ...]).

  Attributes:
    obs: [N, T, obs] the observation acted on at each step.
    action: [N, T] int32 the greedy action.
    reward: [N, T] the reward of the step.
    alive: [N, T] 1 where the step was taken before the episode terminated.
    qpos: [N, T, nq] the physics positions acted on (only with ``with_qpos``), for rendering.
  """

  obs: jax.Array
  action: jax.Array
  reward: jax.Array
  alive: jax.Array
  qpos: jax.Array | None = None

  @property
  def returns(self) -> jax.Array:
    """[N] each episode's return."""
    return jnp.sum(self.alive * self.reward, axis=1)


def greedy(network, params) -> Callable[[jax.Array], jax.Array]:
  """``policy(obs [..., obs]) -> action [...]``: the argmax of the network's outputs."""
  return lambda obs: jnp.argmax(network.apply({"params": params}, obs), axis=-1)


def rollout(env, network, params: Any, key: jax.Array, num_episodes: int, max_steps: int,
            with_qpos: bool = False) -> Trajectory:
  """Runs ``num_episodes`` greedy episodes of ``max_steps`` steps in parallel.

  The physics runs on after a termination, with ``alive`` 0, so every episode has the same
  length; consumers weigh steps by ``alive``.

  Args:
    env: an unbatched env (``nnrl.envs.WheeledCartPole``).
    network: the acting network (``agent.network``); params its parameters (no run axis;
      vmap for several).
    key: PRNG key (raw uint32 [2]) choosing the start states.
    num_episodes, max_steps: static sizes.
    with_qpos: also record the physics positions (for rendering).
  """
  policy = greedy(network, params)
  states = jax.vmap(env.reset)(jax.random.split(key, num_episodes))

  def step(carry, _):
    state, alive = carry
    action = policy(state.obs)
    next_state = jax.vmap(env.step)(state, action)
    record = (state.obs, action.astype(jnp.int32), next_state.reward, alive,
              state.pipeline_state.qpos if with_qpos else None)
    return (next_state, alive * (1.0 - next_state.done)), record

  _, (obs, action, reward, alive, qpos) = jax.lax.scan(
      step, (states, jnp.ones((num_episodes,))), None, length=max_steps)
  time_second = lambda x: None if x is None else jnp.swapaxes(x, 0, 1)
  return Trajectory(*(time_second(x) for x in (obs, action, reward, alive, qpos)))


def evaluate(env, network, params: Any, key: jax.Array, num_episodes: int = 100,
             max_steps: int | None = None) -> jax.Array:
  """Returns of ``num_episodes`` greedy episodes from random starts, float32 [num_episodes].

  ``max_steps``: the time limit; None: the env's (``env.episode_length``).
  """
  max_steps = env.episode_length if max_steps is None else max_steps
  return rollout(env, network, params, key, num_episodes, max_steps).returns
