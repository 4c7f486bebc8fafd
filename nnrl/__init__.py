"""nnrl: non-negative, part-based deep reinforcement learning in JAX.

Reference implementation of Kirtas et al., "Using Part-based Representations
for Explainable Deep Reinforcement Learning" (ECML PKDD 2023): a PPO agent whose
actor is initialised from an exponential distribution and kept non-negative by
ASGA, ``theta <- |theta + eta * grad|``.

The optax pieces import light; the environment and trainer (which load MuJoCo
and MJX) are imported on first use.
"""

import importlib
from typing import TYPE_CHECKING

from nnrl.initializers import exponential
from nnrl.optim import asga, csga, non_negative

if TYPE_CHECKING:  # what the lazy names below are, for type checkers and IDEs; never run
  from nnrl.agents import AGENTS, EpisodicPPOConfig, HParams, VectorisedPPOConfig, make_agent
  from nnrl.envs import WheeledCartPole, wrap_for_training
  from nnrl.methods import METHODS
  from nnrl.policy import evaluate, rollout
  from nnrl.training.presets import PRESETS

_LAZY = {
    "WheeledCartPole": "nnrl.envs",
    "wrap_for_training": "nnrl.envs",
    "AGENTS": "nnrl.agents",
    "make_agent": "nnrl.agents",
    "EpisodicPPOConfig": "nnrl.agents",
    "VectorisedPPOConfig": "nnrl.agents",
    "HParams": "nnrl.agents",
    "METHODS": "nnrl.methods",
    "PRESETS": "nnrl.training.presets",
    "evaluate": "nnrl.policy",
    "rollout": "nnrl.policy",
}

__all__ = ["asga", "csga", "exponential", "non_negative", *_LAZY]
__version__ = "0.1.0"


def __getattr__(name: str):
  if name in _LAZY:
    return getattr(importlib.import_module(_LAZY[name]), name)
  raise AttributeError(f"module 'nnrl' has no attribute {name!r}")
