"""nnrl: non-negative, part-based deep reinforcement learning in JAX.

Reference implementation of Kirtas et al., "Using Part-based Representations
for Explainable Deep Reinforcement Learning" (ECML PKDD 2023): a PPO agent whose
actor is initialised from an exponential distribution and kept non-negative by
ASGA, ``theta <- |theta + eta * grad|``.
"""

from nnrl.initializers import exponential
from nnrl.optim import asga, csga

__all__ = ["asga", "csga", "exponential"]
__version__ = "0.1.0"
