"""nnrl: non-negative, part-based deep reinforcement learning in JAX.

Reference implementation of Kirtas et al., "Using Part-based Representations
for Explainable Deep Reinforcement Learning" (ECML PKDD 2023): a PPO agent whose
actor is initialised from an exponential distribution and kept non-negative by
ASGA, ``theta <- |theta + eta * grad|``.

The optax pieces import light; the environment and trainer (which load MuJoCo
and MJX) are imported on first use.
"""

import importlib

from nnrl.initializers import exponential
from nnrl.optim import asga, csga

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

__all__ = ["asga", "csga", "exponential", *_LAZY]
__version__ = "0.1.0"


def __getattr__(name: str):
  if name in _LAZY:
    return getattr(importlib.import_module(_LAZY[name]), name)
  raise AttributeError(f"module 'nnrl' has no attribute {name!r}")
