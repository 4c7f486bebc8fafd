"""Environments: the Deepbots wheeled cart-pole in MJX and its training wrappers.

Typical use by a trainer (B envs; details in `nnrl.envs.autoreset`)::

  env = WheeledCartPole()                      # model="rolling" (default) or "contact"
  train_env = wrap_for_training(env, episode_length=195)
  state = train_env.reset(jax.random.split(key, B))   # keys uint32 [B, 2]
  state = train_env.step(state, actions)              # actions int32 [B]: 0 fwd, 1 back
  # state.obs float32 [B, 4] in [0, 1]; state.reward, state.done float32 [B];
  # done = termination or truncation; after a done step obs is the next episode's start.
  # state.info['truncation'] [B]: time limit hit (bootstrap); state.info['last_obs'] [B, 4]:
  # the obs reached before auto-reset; state.info['episode_return'] / ['episode_length']
  # [B]: at a step where done == 1, the finished episode's return and length.
"""

import contextlib
import io

# mujoco.mjx prints "Failed to import warp" on import when its optional GPU
# backend (NVIDIA Warp) is absent, as it always is on a CPU; keep that line out
# of every user's output. Real import errors still raise.
with contextlib.redirect_stdout(io.StringIO()):
  from mujoco import mjx  # noqa: F401

from nnrl.envs.autoreset import RandomAutoResetWrapper, wrap_for_training
from nnrl.envs.wheeled_cartpole import (
    ACTION_NAMES,
    OBSERVATION_NAMES,
    OBSERVATION_RANGES,
    WheeledCartPole,
)

__all__ = [
    "ACTION_NAMES",
    "OBSERVATION_NAMES",
    "OBSERVATION_RANGES",
    "RandomAutoResetWrapper",
    "WheeledCartPole",
    "wrap_for_training",
]
