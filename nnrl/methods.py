"""The methods the paper compares, as named configurations of the acting network.

A method fixes how the acting network's parameters start (a PPO actor; a DQN's
Q-network) and which projection, if any, keeps them non-negative after every
update. Its family says which agents it trains:

=====================  ======  ===========================  ==========================
method                 family  initialisation               projection (last in chain)
=====================  ======  ===========================  ==========================
``asga``               ppo     Exp(rate), weights & biases  ``nnrl.asga()``: |p + u|
``csga-kaiming``       ppo     Kaiming normal, then clipped ``nnrl.csga()``: max(0, p + u)
``csga-xavier``        ppo     Xavier normal, then clipped  ``nnrl.csga()``
``unconstrained``      ppo     LeCun normal (flax default)  none (standard PPO)
``dqn-asga``           dqn     Exp(rate), weights & biases  ``nnrl.asga()``
``dqn-csga-kaiming``   dqn     Kaiming normal, then clipped ``nnrl.csga()``
``dqn-csga-xavier``    dqn     Xavier normal, then clipped  ``nnrl.csga()``
``dqn``                dqn     LeCun normal                 none (standard DQN)
=====================  ======  ===========================  ==========================

CSGA's initial parameters are clipped to ``max(0, theta)`` so that the network it
trains is non-negative from the start, as the clipping rule implies.

The methods are plain data: the command line lists and checks them without importing JAX,
flax or optax (issue 29), which load when a projection or an actor is first built.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
  import jax
  import optax


@dataclasses.dataclass(frozen=True)
class Method:
  """One training method: how the acting network starts, and what keeps it non-negative.

  Attributes:
    name: the name used on the command line and in outputs.
    init: "exponential", "kaiming", "xavier" or "lecun".
    projection_name: the projection chained last, by its name in ``nnrl.optim`` ("asga",
      "csga"), or None; ``projection`` is its factory.
    clip_init: whether the initial parameters are clipped at 0.
    family: the agents it trains: "ppo" (an actor) or "dqn" (a Q-network).
  """

  name: str
  init: str
  projection_name: str | None
  clip_init: bool = False
  family: str = "ppo"

  @property
  def projection(self) -> Callable[[], optax.GradientTransformation] | None:
    """The factory of the projection chained last (``nnrl.asga``, ``nnrl.csga``), or None."""
    if self.projection_name is None:
      return None
    from nnrl import optim  # optax loads here, when an optimiser is built (module docstring)
    return getattr(optim, self.projection_name)

  @property
  def network_name(self) -> str:
    """What the acting network is called in outputs: "actor", or "Q-network" (family "dqn")."""
    return "Q-network" if self.family == "dqn" else "actor"


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("asga", "exponential", "asga"),
        Method("csga-kaiming", "kaiming", "csga", clip_init=True),
        Method("csga-xavier", "xavier", "csga", clip_init=True),
        Method("unconstrained", "lecun", None),
        Method("dqn-asga", "exponential", "asga", family="dqn"),
        Method("dqn-csga-kaiming", "kaiming", "csga", clip_init=True, family="dqn"),
        Method("dqn-csga-xavier", "xavier", "csga", clip_init=True, family="dqn"),
        Method("dqn", "lecun", None, family="dqn"),
    )
}


def init_actor(method: Method, key: jax.Array, observation_size: int, num_actions: int,
               exponential_rate: jax.typing.ArrayLike = 100.0, bias: float | None = None):
  """Initial actor parameters of ``method`` (a flax params dict).

  Args:
    method: the method.
    key: PRNG key.
    observation_size: length of an observation.
    num_actions: number of discrete actions.
    exponential_rate: rate of the exponential initialiser (may be traced, so a
      sweep can vmap over it).
    bias: None for the method's own biases (asga: Exp(rate), like the weights; the others:
      0, flax's default), or a constant every bias starts at: the first author's ``exp_init``
      draws only the weights from Exp(rate) and ``fill_bias`` sets the biases to a constant
      (eakirtas/nn_isomorphics_24, ``nnn/init/initializers.py``).
  """
  import jax  # here, not at the top: reading METHODS needs no JAX (module docstring)
  import jax.numpy as jnp

  from nnrl.initializers import exponential
  from nnrl.networks import Actor
  if method.init == "exponential":
    init = exponential(exponential_rate)
    actor = Actor(num_actions=num_actions, kernel_init=init, bias_init=init)
  else:
    kernel_init = {
        "kaiming": jax.nn.initializers.he_normal(),
        "xavier": jax.nn.initializers.glorot_normal(),
        "lecun": jax.nn.initializers.lecun_normal(),
    }[method.init]
    actor = Actor(num_actions=num_actions, kernel_init=kernel_init)
  params = actor.init(key, jnp.zeros((observation_size,)))["params"]
  if bias is not None:
    params = {layer: {name: jnp.full_like(p, bias) if name == "bias" else p for name, p in leaves.items()}
              for layer, leaves in params.items()}
  if method.clip_init:
    params = jax.tree.map(lambda p: jnp.maximum(p, 0.0), params)
  return params
