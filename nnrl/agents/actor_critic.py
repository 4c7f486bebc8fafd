"""What both PPO agents are beyond PPO's maths: an actor and a critic, their state and metrics.

``nnrl.agents.episodic_ppo`` (Algorithm 1) and ``nnrl.agents.vectorised_ppo`` differ in how
they collect data and walk it in minibatches; the rest is here. :class:`PPOAgent` holds the
two networks, their optimisers, an optional teacher's settings (``nnrl.agents.distillation``),
the fresh state and the non-finite guard of an update; :class:`PPOState` is what a run
carries, :class:`PPOMetrics` what an update reports. The losses they bind are
``nnrl.agents.ppo``'s.
"""

import dataclasses
import functools
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from nnrl.agents.base import AgentCore, HParams, RunStatus, apply_if_finite, initial_status
from nnrl.agents.configs import Distillation
from nnrl.agents.distillation import Teacher, distillation_scale, student_actor_loss
from nnrl.agents.optimizers import init_with_rate, make_optimizer
from nnrl.agents.ppo import actor_loss
from nnrl.methods import init_actor
from nnrl.networks import Critic


class ActorCritic(NamedTuple):
  """The learned part of a PPO run: both networks' parameters and optimiser states."""

  actor_params: Any
  critic_params: Any
  actor_opt_state: Any
  critic_opt_state: Any


@flax.struct.dataclass(kw_only=True)
class PPOState(RunStatus):
  """Everything one PPO run carries from update to update (with the fields of ``RunStatus``).

  Attributes:
    actor_params, critic_params: network parameters.
    actor_opt_state, critic_opt_state: optax states (the learning rates inside).
    key: PRNG key.
    teacher: the run's teacher (``nnrl.agents.distillation.Teacher``), or None without one.
  """

  actor_params: Any
  critic_params: Any
  actor_opt_state: Any
  critic_opt_state: Any
  key: jax.Array
  teacher: Teacher | None = None


class PPOMetrics(NamedTuple):
  """What one chunk reports: leaves [U] for its U updates (means over each update's minibatch steps)."""

  actor_loss: jax.Array
  critic_loss: jax.Array
  entropy: jax.Array
  approx_kl: jax.Array
  applied: jax.Array  # whether the update changed the parameters
  # With a teacher (nnrl.agents.distillation), the unweighted distillation terms; None without.
  output_kl: jax.Array | None = None
  pkt: jax.Array | None = None


@dataclasses.dataclass(frozen=True)
class PPOAgent(AgentCore):
  """The part of a PPO agent that does not depend on how it collects data (module docstring).

  Attributes:
    network: the actor (logits out).
    critic: the value network.
    distillation: the static settings of distillation from a teacher, or None (plain PPO).
  """

  critic: Critic
  distillation: Distillation | None = None

  @property
  def actor_tx(self) -> optax.GradientTransformation:
    return make_optimizer(self.config.actor_optimizer, self.config.max_grad_norm, self.method.projection)

  @property
  def critic_tx(self) -> optax.GradientTransformation:
    return make_optimizer(self.config.critic_optimizer, self.config.max_grad_norm)

  def acting_params(self, state: PPOState):
    return state.actor_params

  def saved_params(self, state: PPOState) -> dict[str, Any]:
    return {"actor": state.actor_params, "critic": state.critic_params}

  def fresh_state(self, state_class: type, actor_key: jax.Array, critic_key: jax.Array, key: jax.Array,
                  hparams: HParams, teacher: Teacher | None, **own) -> PPOState:
    """A fresh ``state_class`` state: the actor (by the agent's method), the critic, their optimisers' states.

    Args:
      state_class: :class:`PPOState` or an agent's subclass of it, whose own fields are ``own``.
      actor_key, critic_key: the networks' PRNG keys; ``key`` the state's.
      hparams: the run's traced hyperparameters (learning rates, exponential rate).
      teacher: the run's teacher, or None.
    """
    observation_size = self.env.observation_size
    actor_params = init_actor(self.method, actor_key, observation_size, self.env.action_size,
                              hparams.exponential_rate, self.config.actor_bias_init)
    critic_params = self.critic.init(critic_key, jnp.zeros((observation_size,)))["params"]
    # asarray(float32) drops a weak type, so a chunk's output state has exactly the input's
    # types and a jitted chunk never retraces.
    return state_class(
        actor_params=actor_params, critic_params=critic_params,
        actor_opt_state=init_with_rate(self.actor_tx, actor_params, hparams.actor_lr),
        critic_opt_state=init_with_rate(self.critic_tx, critic_params, hparams.critic_lr),
        key=key, teacher=teacher, **initial_status(hparams, self.config.episodes), **own)

  def actor_objective(self, state: PPOState, episodes: jax.Array):
    """The actor's loss: PPO's (``nnrl.agents.ppo.actor_loss``), or with a teacher the student's
    at the point of the schedule that ``episodes`` (the episodes done) reaches."""
    if self.distillation is None:
      return actor_loss
    return functools.partial(student_actor_loss, setup=self.distillation, teacher=state.teacher,
                             scale=distillation_scale(self.distillation.schedule, episodes, self.config.episodes))

  def zero_sums(self) -> tuple[jax.Array, ...]:
    """The running sums of an update's metrics: PPOMetrics' losses (with a teacher, its two terms too)."""
    return (jnp.float32(0),) * (4 if self.distillation is None else 6)

  def keep_finite(self, state: PPOState, live: jax.Array, losses, new) -> tuple[PPOState, jax.Array]:
    """``state`` with the update ``new`` (actor, critic, optimiser states) where ``live`` and
    finite (``nnrl.agents.base.apply_if_finite``); returns (state, applied)."""
    old = ActorCritic(state.actor_params, state.critic_params, state.actor_opt_state, state.critic_opt_state)
    new = ActorCritic(*new)
    kept, applied, nonfinite_update = apply_if_finite(state, live, losses, new, old, new[:2])
    return state.replace(**kept._asdict(), nonfinite_update=nonfinite_update), applied
