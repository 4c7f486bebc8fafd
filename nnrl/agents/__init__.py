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
"""

from nnrl.agents.base import Agent, HParams, RunStatus
from nnrl.agents.dqn import DQN, DQNConfig, make_dqn
from nnrl.agents.episodic_ppo import EpisodicPPO, EpisodicPPOConfig, make_episodic_ppo
from nnrl.agents.vectorised_ppo import VectorisedPPO, VectorisedPPOConfig, make_vectorised_ppo
from nnrl.episode_log import FIELDS as EPISODE_FIELDS

AGENTS = {
    "episodic-ppo": (EpisodicPPOConfig, make_episodic_ppo),
    "vectorised-ppo": (VectorisedPPOConfig, make_vectorised_ppo),
    "dqn": (DQNConfig, make_dqn),
}


def agent_name(config) -> str:
  """The name in ``AGENTS`` of the agent that ``config`` configures."""
  for name, (config_class, _) in AGENTS.items():
    if isinstance(config, config_class):
      return name
  raise TypeError(f"{type(config).__name__} is not the configuration of an nnrl agent")


def make_agent(config, env, method, distillation=None) -> Agent:
  """The agent that ``config`` configures, for ``method`` on the unbatched ``env``.

  ``distillation`` (``nnrl.agents.distillation.Distillation``): the PPO agents' teacher
  settings; only they take it (``nnrl.training.config`` refuses a teacher for the others).
  """
  make = AGENTS[agent_name(config)][1]
  return make(config, env, method) if distillation is None else make(config, env, method, distillation)


__all__ = ["AGENTS", "DQN", "DQNConfig", "EPISODE_FIELDS", "Agent", "EpisodicPPO", "EpisodicPPOConfig", "HParams",
           "RunStatus", "VectorisedPPO", "VectorisedPPOConfig", "agent_name", "make_agent", "make_dqn",
           "make_episodic_ppo", "make_vectorised_ppo"]
