"""Environments: the Deepbots wheeled cart-pole in MJX and its training wrappers.

Typical use by a trainer (B envs; details in `nnrl.envs.autoreset`)::

  env = WheeledCartPole()                      # model="rolling" (default) or "contact"
  train_env = wrap_for_training(env)          # time limit: env.episode_length (195)
  state = train_env.reset(jax.random.split(key, B))   # keys uint32 [B, 2]
  state = train_env.step(state, actions)              # actions int32 [B]: 0 fwd, 1 back
  # state.obs float32 [B, 4] in [0, 1]; state.reward, state.done float32 [B];
  # done = termination or truncation; after a done step obs is the next episode's start.
  # state.info['truncation'] [B]: time limit hit (bootstrap); state.info['last_obs'] [B, 4]:
  # the obs reached before auto-reset; state.info['episode_return'] / ['episode_length']
  # [B]: at a step where done == 1, the finished episode's return and length.

Importing this package registers the cart-pole with Brax: ``brax.envs.get_environment(
"wheeled_cartpole", **kwargs)`` is ``WheeledCartPole(**kwargs)`` (Brax's trainers also need
`nnrl.envs.brax_interop`). The same world on MuJoCo's C library, as a Gymnasium env, is
`nnrl.envs.gymnasium_env` (``nnrl/WheeledCartPole-v0``; needs the ``gymnasium`` extra).
"""

import contextlib
import io

# mujoco.mjx prints "Failed to import warp" on import when its optional GPU
# backend (NVIDIA Warp) is absent, as it always is on a CPU; keep that line out
# of every user's output. Real import errors still raise.
with contextlib.redirect_stdout(io.StringIO()):
  from mujoco import mjx  # noqa: F401

from brax import envs as brax_envs

from nnrl.envs.autoreset import RandomAutoResetWrapper, wrap_for_training
from nnrl.envs.wheeled_cartpole import (
    ACTION_NAMES,
    EPISODE_LENGTH,
    OBSERVATION_NAMES,
    OBSERVATION_RANGES,
    WheeledCartPole,
)

# A registry entry, not a patch: Brax's own environments are registered the same way.
BRAX_NAME = "wheeled_cartpole"
brax_envs.register_environment(BRAX_NAME, WheeledCartPole)

__all__ = [
    "ACTION_NAMES",
    "BRAX_NAME",
    "EPISODE_LENGTH",
    "OBSERVATION_NAMES",
    "OBSERVATION_RANGES",
    "RandomAutoResetWrapper",
    "WheeledCartPole",
    "wrap_for_training",
]
