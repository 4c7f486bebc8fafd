"""The paper's Figure 3: a frozen actor's input optimised toward each action.

Input optimisation minimises ``mean((softmax(actor(x)) - one_hot(action))^2)`` over ``x`` with
``optax.chain(optax.sgd(lr), nnrl.asga())``: ASGA keeps ``x >= 0`` by reflection at 0 (the
paper's sign-preserving update); after each step ``x`` is clipped at 1, the top of the
environment's observation range. The reflection never lands on 0: an input pushed down settles
where ``|x - lr * g| = x``, at ``lr * g / 2``. The default is a fixed ``INPUT_STEPS`` steps at
``INPUT_LR`` (``nnrl.analysis.defaults``; the paper: 5 epochs); explain.md reports the loss after
5 steps and after all of them, and the figure draws the loss curves. The starts are 0.5
everywhere, then ``NUM_RANDOM_STARTS`` draws of N(0.5, 0.2) clipped to [0, 1].

References:
  Kirtas et al., "Using Part-based Representations for Explainable Deep Reinforcement
  Learning", ECML PKDD 2023 (arXiv:2408.11455), Section 5, Figure 3.
"""

import functools

import jax
import jax.numpy as jnp
import optax

from nnrl.analysis.decomposition import layer_responses
from nnrl.analysis.defaults import INPUT_LR, INPUT_STEPS
from nnrl.optim import asga

START_MEAN, START_STD, NUM_RANDOM_STARTS = 0.5, 0.2, 2
PAPER_EPOCHS = 5  # the paper optimises the input for 5 epochs
# A loss change below this is no change: the step from which the optimisation has converged.
CONVERGED_DELTA = 1e-6


def input_loss(actor_params: dict, obs: jax.Array, target_action: jax.Array) -> jax.Array:
  """MSE between the policy at obs [4] and the one-hot target action (int []): []."""
  probabilities = layer_responses(actor_params, obs)["probabilities"]
  one_hot = jax.nn.one_hot(target_action, probabilities.shape[-1])
  return jnp.mean((probabilities - one_hot) ** 2)


def optimise_input(actor_params: dict, start: jax.Array, target_action: jax.Array,
                   steps: int = INPUT_STEPS, lr: float = INPUT_LR) -> tuple[jax.Array, jax.Array]:
  """Optimises one observation toward an action with the actor frozen (jit-able).

  Args:
    actor_params: the actor's flax params (not changed).
    start: the initial observation [4] in [0, 1].
    target_action: int [], the action whose probability is raised.
    steps: number of SGD steps (static).
    lr: SGD learning rate.

  Returns:
    (the optimised observation [4] in [0, 1], the loss before each step and after the
    last one [steps + 1]).
  """
  optimiser = optax.chain(optax.sgd(lr), asga())

  def step(carry, _):
    obs, state = carry
    loss, grad = jax.value_and_grad(input_loss, argnums=1)(actor_params, obs, target_action)
    updates, state = optimiser.update(grad, state, obs)
    # ASGA already keeps obs >= 0; observations never exceed 1 either, so clip there.
    obs = jnp.minimum(optax.apply_updates(obs, updates), 1.0)
    return (obs, state), loss

  (obs, _), losses = jax.lax.scan(step, (start, optimiser.init(start)), length=steps)
  final_loss = input_loss(actor_params, obs, target_action)
  return obs, jnp.concatenate([losses, final_loss[None]])


@functools.partial(jax.jit, static_argnames=("num_actions", "steps"))
def input_optimisation(actor_params: dict, starts: jax.Array, num_actions: int = 2,
                       steps: int = INPUT_STEPS, lr: float = INPUT_LR) -> dict[str, jax.Array]:
  """Every start optimised toward every action (vmapped; Figure 3).

  Args:
    actor_params: the actor's flax params.
    starts: initial observations [R, 4].
    num_actions: a static int; the number of actions A.
    steps, lr: as in `optimise_input`.

  Returns:
    {"starts": [R, 4], "results": [R, A, 4], "losses": [R, A, steps + 1],
    "start_probabilities" / "result_probabilities": [R, A] of the target action}.
  """
  actions = jnp.arange(num_actions)
  per_action = jax.vmap(optimise_input, in_axes=(None, None, 0, None, None))
  results, losses = jax.vmap(per_action, in_axes=(None, 0, None, None, None))(
      actor_params, starts, actions, steps, lr)
  start_probabilities = layer_responses(actor_params, starts)["probabilities"]  # [R, A]
  result_probabilities = layer_responses(actor_params, results)["probabilities"]  # [R, A, A]
  return {"starts": starts, "results": results, "losses": losses,
          "start_probabilities": start_probabilities,
          "result_probabilities": jnp.diagonal(result_probabilities, axis1=-2, axis2=-1)}


def input_starts(key: jax.Array, num_inputs: int = 4) -> jax.Array:
  """Figure 3's starts [1 + NUM_RANDOM_STARTS, num_inputs]: 0.5, then clipped N(0.5, 0.2)."""
  draws = START_MEAN + START_STD * jax.random.normal(key, (NUM_RANDOM_STARTS, num_inputs))
  return jnp.concatenate([jnp.full((1, num_inputs), START_MEAN), jnp.clip(draws, 0.0, 1.0)])
