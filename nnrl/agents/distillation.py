"""Distillation of a trained teacher actor into a PPO student: the losses.

The paper's last item of future work (issue 31): guide a non-negative actor with an
unconstrained one. Two terms, each with a traced weight, are added to the student's PPO loss
(or replace it, ``Distillation.pure``), both on the minibatch's states:

* output distillation: ``KL(teacher policy || student policy)`` per state (Rusu et al. 2016);
* PKT on a hidden layer (Passalis and Tefas 2018): the cosine-similarity kernel of each
  network's hidden representations, turned into conditional distributions ``p(j | i)`` over the
  other samples of the minibatch, and the KL from the teacher's to the student's.

The teacher is the student's architecture (``nnrl.networks.Actor``) with parameters of its
own; they reach the compiled program as data (:class:`Teacher`, part of the training state), so
one program serves any teacher and the runs beside it. The projection (ASGA, CSGA) stays last
in the student's optimiser chain: distillation only changes the gradient it projects. The
static settings (which layer, schedule, states) are :class:`~nnrl.agents.configs.Distillation`.

References:
  Rusu et al., "Policy Distillation", ICLR 2016 (arXiv:1511.06295).
  Passalis and Tefas, "Learning Deep Representations with Probabilistic Knowledge Transfer",
  ECCV 2018 (arXiv:1803.10837).
  Kirtas et al., "Using Part-based Representations for Explainable Deep Reinforcement
  Learning", ECML PKDD 2023, Section 6 (future work).
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from nnrl.agents.configs import Distillation
from nnrl.agents.optimizers import remaining_share
from nnrl.agents.ppo import actor_loss, masked_mean
from nnrl.networks import relu2

# Floor of a representation's norm (a dead layer's zero vector has no direction) and of a
# conditional distribution's normaliser: the eps of Passalis and Tefas's own code.
PKT_EPS = 1e-7


class Teacher(NamedTuple):
  """The teacher of one run, as traced data (vmapped: leaves [R, ...]).

  Attributes:
    params: the teacher actor's flax params (the student's architecture).
    output_weight: float32 [], the weight of the output KL.
    pkt_weight: float32 [], the weight of PKT.
  """

  params: Any
  output_weight: jax.Array
  pkt_weight: jax.Array


def logits_and_hidden(actor, params, obs: jax.Array, layer: str) -> tuple[jax.Array, jax.Array]:
  """The actor's logits [N, actions] and ``layer``'s ReLU2 response [N, width] on obs [N, obs].

  One forward pass: flax captures the layer's Dense output, the activation is applied here as
  ``nnrl.networks.Actor`` applies it, so the network module stays as it is.
  """
  logits, captured = actor.apply({"params": params}, obs, capture_intermediates=lambda module, _: module.name == layer,
                                 mutable=["intermediates"])
  return logits, relu2(captured["intermediates"][layer]["__call__"][0])


def policy_kl(teacher_logits: jax.Array, student_logits: jax.Array, mask: jax.Array | None = None) -> jax.Array:
  """Mean over states of ``KL(softmax(teacher) || softmax(student))``: logits [N, actions] -> [].

  Rusu et al.'s loss at temperature 1 (their teachers were DQNs whose Q-values needed a
  sharpening temperature; a PPO teacher's logits already are a policy). ``mask`` [N]: 1 for a
  real state, 0 for padding.
  """
  per_state = optax.losses.kl_divergence_with_log_targets(jax.nn.log_softmax(student_logits),
                                                          jax.nn.log_softmax(teacher_logits))
  return masked_mean(per_state, mask)


def similarity_distributions(features: jax.Array, mask: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
  """PKT's conditional distributions of a minibatch's representations, features [N, d].

  The kernel is the cosine similarity mapped to [0, 1], ``K(a, b) = (cos(a, b) + 1) / 2``; row
  i is ``p(j | i) = K(x_i, x_j) / sum_{k != i} K(x_i, x_k)`` over the real samples j != i.

  Returns:
    (p [N, N], pairs [N, N] bool: where p is defined, off the diagonal between real samples).
  """
  n = features.shape[0]
  unit = features / optax.safe_norm(features, PKT_EPS, axis=-1, keepdims=True)
  kernel = 0.5 * (unit @ unit.T + 1.0)
  real = jnp.ones((n,), bool) if mask is None else mask > 0
  pairs = real[:, None] & real[None, :] & ~jnp.eye(n, dtype=bool)
  kernel = jnp.where(pairs, kernel, 0.0)
  return kernel / jnp.maximum(kernel.sum(axis=-1, keepdims=True), PKT_EPS), pairs


def pkt_loss(teacher_features: jax.Array, student_features: jax.Array, mask: jax.Array | None = None) -> jax.Array:
  """Probabilistic knowledge transfer: the mean over anchors i of ``KL(q(. | i) || p(. | i))``.

  ``q`` from the teacher's representations [N, d_t], ``p`` from the student's [N, d_s] (the
  widths may differ: only similarities are compared). Passalis and Tefas sum over anchors;
  the mean keeps the weight's meaning when a minibatch is short (the episodic agent's last
  one), and an anchor without two real neighbours contributes nothing (its distribution is
  certain). ``mask`` [N]: 1 for a real sample.
  """
  q, pairs = similarity_distributions(jax.lax.stop_gradient(teacher_features), mask)
  p, _ = similarity_distributions(student_features, mask)
  # log of 1 off the pairs: kl_divergence's `where` drops them, and no 0 * log 0 reaches the gradient.
  per_anchor = optax.losses.kl_divergence(jnp.log(jnp.where(pairs, p, 1.0)), q, where=pairs)
  return masked_mean(per_anchor, pairs.any(axis=-1).astype(jnp.float32))


def distillation_scale(schedule: str, episodes_done: jax.Array, episodes: int) -> jax.Array:
  """The factor on both weights after ``episodes_done`` of the run's ``episodes``: 1, or linear to 0."""
  if schedule == "constant":
    return jnp.float32(1.0)
  return remaining_share(episodes_done, episodes)


def student_actor_loss(actor, actor_params, obs: jax.Array, action: jax.Array, old_log_prob: jax.Array,
                       advantage: jax.Array, clip_eps: float, entropy_coef: float = 0.0, mask: jax.Array | None = None,
                       *, setup: Distillation, teacher: Teacher, scale: jax.Array):
  """``nnrl.agents.ppo.actor_loss`` (unless ``setup.pure``) plus the weighted distillation terms.

  The arguments before ``setup`` are ``actor_loss``'s, so an agent calls either the same way.

  Args:
    setup: the static settings; teacher: the run's teacher and weights; scale: the schedule's
      factor on both weights (:func:`distillation_scale`).

  Returns:
    (loss [], (entropy [], approximate KL [], output KL [], PKT [])): the two distillation
    terms unweighted, for the log.
  """
  ppo_loss, (entropy, approx_kl) = actor_loss(actor, actor_params, obs, action, old_log_prob, advantage, clip_eps,
                                              entropy_coef, mask)
  student_logits, student_hidden = logits_and_hidden(actor, actor_params, obs, setup.layer)
  teacher_logits, teacher_hidden = jax.lax.stop_gradient(logits_and_hidden(actor, teacher.params, obs, setup.layer))
  output = policy_kl(teacher_logits, student_logits, mask)
  pkt = pkt_loss(teacher_hidden, student_hidden, mask)
  distill = scale * (teacher.output_weight * output + teacher.pkt_weight * pkt)
  return (distill if setup.pure else ppo_loss + distill), (entropy, approx_kl, output, pkt)


def behaviour_params(setup: Distillation | None, state) -> Any:
  """The parameters that act in the training rollouts: the student's, or the teacher's."""
  if setup is not None and setup.states == "teacher":
    return state.teacher.params
  return state.actor_params


def greedy_agreement(network, student_params, teacher_params, obs: jax.Array, weights: jax.Array) -> jax.Array:
  """The weighted share of states [..., obs] where both networks' greedy actions agree: [].

  ``weights`` [...]: e.g. a rollout's ``alive`` (1 for a step taken, 0 after the end).
  """
  same = (jnp.argmax(network.apply({"params": student_params}, obs), -1)
          == jnp.argmax(network.apply({"params": teacher_params}, obs), -1))
  return jnp.sum(weights * same) / jnp.maximum(jnp.sum(weights), 1.0)
