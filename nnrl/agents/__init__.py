"""The training algorithms, side by side behind one small surface (``nnrl.agents.base``).

``AGENTS`` maps an agent's name to ``(config class, factory)``; the factory is
``make(config, env, method) -> Agent`` with ``env`` an unbatched ``WheeledCartPole``:

=================  ==========================================================  ===============
agent              what it is                                                   presets
=================  ==========================================================  ===============
``episodic-ppo``   the paper's Algorithm 1: one env, an update after each episode  ``paper``
``vectorised-ppo`` PureJaxRL-style PPO: many envs, an update per fixed rollout     ``vectorised``, ``tuned``
``dqn``            (dueling, double) DQN: many envs, replay, a target network       ``dqn``
=================  ==========================================================  ===============

The config classes are plain data (``nnrl.agents.configs``) and import at once; the agents
load JAX, flax and optax, and are imported on first use (PEP 562), so that a run's settings
are checked, and bad ones refused, without them (issue 29).
"""

import functools
import importlib
from typing import TYPE_CHECKING

from nnrl.agents.configs import CONFIGS, DQNConfig, EpisodicPPOConfig, VectorisedPPOConfig, agent_name

if TYPE_CHECKING:  # what the lazy names below are, for type checkers and IDEs; never run
  from nnrl.agents.base import Agent, HParams, RunStatus
  from nnrl.agents.dqn import DQN, make_dqn
  from nnrl.agents.episodic_ppo import EpisodicPPO, make_episodic_ppo
  from nnrl.agents.vectorised_ppo import VectorisedPPO, make_vectorised_ppo
  from nnrl.episode_log import FIELDS as EPISODE_FIELDS

  AGENTS: dict[str, tuple[type, object]]

_LAZY = {  # name: (module, its name there)
    "Agent": ("nnrl.agents.base", "Agent"),
    "HParams": ("nnrl.agents.base", "HParams"),
    "RunStatus": ("nnrl.agents.base", "RunStatus"),
    "DQN": ("nnrl.agents.dqn", "DQN"),
    "make_dqn": ("nnrl.agents.dqn", "make_dqn"),
    "EpisodicPPO": ("nnrl.agents.episodic_ppo", "EpisodicPPO"),
    "make_episodic_ppo": ("nnrl.agents.episodic_ppo", "make_episodic_ppo"),
    "VectorisedPPO": ("nnrl.agents.vectorised_ppo", "VectorisedPPO"),
    "make_vectorised_ppo": ("nnrl.agents.vectorised_ppo", "make_vectorised_ppo"),
    "EPISODE_FIELDS": ("nnrl.episode_log", "FIELDS"),
}
# Each agent's factory, by the class of its settings.
_FACTORIES = {EpisodicPPOConfig: "make_episodic_ppo", VectorisedPPOConfig: "make_vectorised_ppo", DQNConfig: "make_dqn"}


def __getattr__(name: str):
  if name in _LAZY:
    module, attribute = _LAZY[name]
    return getattr(importlib.import_module(module), attribute)
  if name == "AGENTS":
    return _agents()
  raise AttributeError(f"module 'nnrl.agents' has no attribute {name!r}")


@functools.cache
def _agents() -> dict[str, tuple[type, object]]:
  """``AGENTS``, built on first use (its factories load JAX), then the same dict every time."""
  return {agent: (config, __getattr__(_FACTORIES[config])) for agent, config in CONFIGS.items()}


def make_agent(config, env, method, distillation=None) -> "Agent":
  """The agent that ``config`` configures, for ``method`` on the unbatched ``env``.

  ``distillation`` (``nnrl.agents.configs.Distillation``): the PPO agents' teacher
  settings; only they take it (``nnrl.settings.config`` refuses a teacher for the others).
  """
  make = _agents()[agent_name(config)][1]
  return make(config, env, method) if distillation is None else make(config, env, method, distillation)


__all__ = ["AGENTS", "DQN", "DQNConfig", "EPISODE_FIELDS", "Agent", "EpisodicPPO", "EpisodicPPOConfig", "HParams",
           "RunStatus", "VectorisedPPO", "VectorisedPPOConfig", "agent_name", "make_agent", "make_dqn",
           "make_episodic_ppo", "make_vectorised_ppo"]
