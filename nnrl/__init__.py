"""nnrl: non-negative, part-based deep reinforcement learning in JAX.

Reference implementation of Kirtas et al., "Using Part-based Representations
for Explainable Deep Reinforcement Learning" (ECML PKDD 2023): a PPO agent whose
actor is initialised from an exponential distribution and kept non-negative by
ASGA, ``theta <- |theta + eta * grad|``.

Every name below is imported on first use (PEP 562): ``import nnrl`` loads nothing, so that
``python -m nnrl.train`` and the other command lines, which import ``nnrl`` first, refuse a
bad command line without loading JAX, optax, flax or MuJoCo (issue 29). ``nnrl.asga`` then
loads optax and JAX; the environment and the trainer load MuJoCo and MJX too.
"""

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # what the lazy names below are, for type checkers and IDEs; never run
  from nnrl.agents import AGENTS, EpisodicPPOConfig, HParams, VectorisedPPOConfig, make_agent
  from nnrl.envs import WheeledCartPole, wrap_for_training
  from nnrl.initializers import exponential
  from nnrl.methods import METHODS
  from nnrl.optim import asga, csga, non_negative
  from nnrl.policy import evaluate, rollout
  from nnrl.settings.presets import PRESETS

_LAZY = {
    "asga": "nnrl.optim",
    "csga": "nnrl.optim",
    "exponential": "nnrl.initializers",
    "non_negative": "nnrl.optim",
    "WheeledCartPole": "nnrl.envs",
    "wrap_for_training": "nnrl.envs",
    "AGENTS": "nnrl.agents",
    "make_agent": "nnrl.agents",
    "EpisodicPPOConfig": "nnrl.agents",
    "VectorisedPPOConfig": "nnrl.agents",
    "HParams": "nnrl.agents",
    "METHODS": "nnrl.methods",
    "PRESETS": "nnrl.settings.presets",
    "evaluate": "nnrl.policy",
    "rollout": "nnrl.policy",
}

__all__ = [*_LAZY]
__version__ = "0.1.0"


def __getattr__(name: str):
  if name in _LAZY:
    return getattr(importlib.import_module(_LAZY[name]), name)
  raise AttributeError(f"module 'nnrl' has no attribute {name!r}")
