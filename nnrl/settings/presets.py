"""Named training presets: the paper's protocol, a vectorised stand-in, and settings tuned on it.

Every choice the paper leaves open is written down here with its reason.

=============  ==================  ============================================================
preset         agent               use it for
=============  ==================  ============================================================
``paper``      ``episodic-ppo``    the paper's experiment (Algorithm 1): what Table 1 compares
``deepbots``   ``episodic-ppo``    the Deepbots tutorial agent's code as it runs (the code base the
                                   paper names), in place of the paper's text wherever they differ
``vectorised`` ``vectorised-ppo``  the paper's hyperparameters on 64 envs x 32 steps per update:
                                   a fast approximation, not the paper's protocol
``tuned``      ``vectorised-ppo``  agents that balance the pole (Adam inside ASGA, annealing)
``dqn``        ``dqn``             non-negative DQN (the paper's future work): dueling, double DQN,
                                   16 envs, replay; the ``dqn-*`` methods
=============  ==================  ============================================================

A preset is plain data (the agents' configs are ``nnrl.agents.configs``'s): the command line
lists and checks them without loading JAX (issue 29).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

from nnrl.agents.configs import DQNConfig, EpisodicPPOConfig, VectorisedPPOConfig, agent_name

if TYPE_CHECKING:
  from nnrl.agents.base import HParams


@dataclasses.dataclass(frozen=True)
class Preset:
  """A complete training recipe.

  Attributes:
    name: the name used by ``--preset``.
    description: one line.
    config: the agent's static settings (its type names the agent, ``nnrl.agents.configs.CONFIGS``).
    actor_lr, critic_lr: learning rates (traced: a sweep varies them).
    exponential_rate: rate of the actor's exponential initialiser (asga).
    reset_noise, observation_range: the env's start-state noise and observation range where
      the recipe has its own (deepbots); None: the env's (``nnrl.settings.envs``). The time limit
      is the env's too: a preset's agent config leaves ``episode_length`` to it.
  """

  name: str
  description: str
  config: Any
  actor_lr: float
  critic_lr: float
  exponential_rate: float = 100.0
  reset_noise: float | None = None
  observation_range: str | None = None

  @property
  def agent(self) -> str:
    return agent_name(self.config)

  @property
  def family(self) -> str:
    """The methods it trains (``nnrl.methods.Method.family``): "ppo" or "dqn", as its agent's config says."""
    return self.config.family

  def hparams(self) -> HParams:
    from nnrl.agents.base import HParams  # JAX arrays: a preset itself is plain data, read without JAX (issue 29)
    return HParams.create(self.actor_lr, self.critic_lr, self.exponential_rate)


PAPER_PRESET = Preset(
    name="paper",
    description="the paper's Algorithm 1: one env, after each episode 5 epochs of minibatches of 8, "
                "actor SGD 0.1, critic SGD 0.003, 10^4 episodes",
    config=EpisodicPPOConfig(
        # Algorithm 1 and Section 4 of the paper.
        minibatch_size=8,
        update_epochs=5,
        actor_optimizer="sgd",
        critic_optimizer="sgd",
        gamma=0.99,
        gae_lambda=0.95,
        advantage="gae",  # line 8: GAE
        clip_eps=0.2,
        episodes=10_000,
        # Left open by the paper, taken from the Deepbots agent it ran on:
        max_grad_norm=0.5,  # clip_grad_norm_(..., 0.5) on each network
        entropy_coef=0.0,  # no entropy term
        normalize_advantages=False,  # the Deepbots agent uses G_t - V(s_t) as it is
        # Not a training choice: episodes per jitted chunk (progress, checkpoints).
        updates_per_chunk=200,
    ),
    actor_lr=0.1,
    critic_lr=0.003,
    exponential_rate=100.0,
)

# Sources: deepbots-tutorials, robotSupervisorSchemeTutorial/full_project/controllers/
# robot_supervisor_controller/: PPO_agent.py ("agent") and robot_supervisor_controller.py
# ("controller"); docs/reproduction.md, "The readings", quotes what each does.
DEEPBOTS_PRESET = Preset(
    name="deepbots",
    description="the Deepbots tutorial agent's code: Monte-Carlo advantage, each episode one minibatch, "
                "Adam 1e-3 / 3e-3, [-1, 1] observations, rest starts",
    config=EpisodicPPOConfig(
        # controller: train_step(batch_size=step + 1) once per episode, so the whole episode
        # is one minibatch (an episode is at most 195 steps), for ppo_update_iters = 5 passes.
        minibatch_size=195,
        update_epochs=5,
        actor_optimizer="adam",  # agent: optim.Adam(actor_net.parameters(), actor_lr)
        critic_optimizer="adam",  # agent: optim.Adam(critic_net.parameters(), critic_lr)
        gamma=0.99,  # agent: gamma=0.99
        advantage="mc",  # agent: Gt unrolled over the episode, advantage = Gt - critic(state), per minibatch
        gae_lambda=0.95,  # unused by "mc"
        clip_eps=0.2,  # agent: clip_param=0.2
        max_grad_norm=0.5,  # agent: clip_grad_norm_(..., max_grad_norm=0.5) on each network
        entropy_coef=0.0,  # agent: no entropy term
        normalize_advantages=False,  # agent: the advantage is used as it is
        episodes=10_000,  # the paper's 10^4 (the tutorial stops at 2000 or when solved)
        updates_per_chunk=200,
    ),
    actor_lr=1e-3,  # agent: actor_lr=0.001
    critic_lr=3e-3,  # agent: critic_lr=0.003
    exponential_rate=100.0,  # not Deepbots': the paper's rate, for asga's actor
    reset_noise=0.0,  # Deepbots resets the world to the upright rest state
    observation_range="symmetric",  # controller: normalize_to_range(..., -1.0, 1.0), cart position unclipped
)

VECTORISED_PRESET = Preset(
    name="vectorised",
    description="the paper's hyperparameters on 64 envs x 32 steps per update (a fast stand-in, "
                "not Algorithm 1)",
    config=VectorisedPPOConfig(
        # The paper (and the Deepbots agent) update after each episode; a
        # vectorised trainer collects 64 envs x 32 steps per update instead.
        # What the paper fixes per sample is kept: 5 epochs over the data in
        # minibatches of 8, so each transition gets 5/8 of an SGD step.
        num_envs=64,
        rollout_length=32,
        minibatch_size=8,
        update_epochs=5,
        actor_optimizer="sgd",
        critic_optimizer="sgd",
        gamma=0.99,
        gae_lambda=0.95,
        clip_eps=0.2,
        max_grad_norm=0.5,  # the Deepbots agent's value; the paper is silent
        entropy_coef=0.0,  # the paper has no entropy bonus
        normalize_advantages=True,  # over each rollout; the paper is silent
        anneal_lr=False,  # the paper's fixed rates
        episodes=10_000,
        updates_per_chunk=10,
    ),
    actor_lr=0.1,
    critic_lr=0.003,
    exponential_rate=100.0,
)

TUNED_PRESET = Preset(
    name="tuned",
    description="tuned on the paper's task: Adam inside ASGA, larger minibatches, annealed learning rates",
    config=VectorisedPPOConfig(
        num_envs=64,
        rollout_length=32,
        # Plain SGD cannot move an actor started at Exp(.) (weights ~ 1/rate):
        # its gradients are tiny. Adam rescales them; ASGA still projects last,
        # so the actor stays non-negative.
        actor_optimizer="adam",
        critic_optimizer="adam",
        minibatch_size=128,
        update_epochs=8,
        gamma=0.99,
        gae_lambda=0.95,
        clip_eps=0.2,
        max_grad_norm=0.5,
        entropy_coef=0.0,
        # Unnormalised advantages gave steadier returns across seeds here.
        normalize_advantages=False,
        # With a fixed rate the stochastic policy keeps swinging (KL ~0.02 per
        # update); decaying both rates to 0 lets every seed settle.
        anneal_lr=True,
        # The paper's 10^4 episodes. Balanced by about 3000; with 7000 the
        # annealing ended too soon for every seed's last 100 stochastic
        # episodes to average 180 (one of 5 seeds reached 176).
        episodes=10_000,
        updates_per_chunk=10,
    ),
    actor_lr=0.01,
    critic_lr=0.005,
    # Larger initial weights (mean 0.1) than the paper's rate 100 learn faster.
    exponential_rate=10.0,
)

DQN_PRESET = Preset(
    name="dqn",
    description="non-negative dueling double DQN: 16 envs, replay 50,000, Adam 3e-4 inside the projection, "
                "3000 episodes",
    # Chosen on dqn-asga, seeds 0-4, from 5-seed runs of 3000-5000 episodes (the comparisons
    # below are between such runs, not a full grid).
    config=DQNConfig(
        num_envs=16,  # an update = 16 env steps + 1 gradient step: 4 methods x 5 seeds fit 5 minutes on 2 cores
        episodes=3_000,  # seeds that learn do so by 1500-2500; 4000-5000 gave as many late collapses as late learners
        updates_per_chunk=1_000,  # 16,000 env steps per seed per chunk: progress every second or two
        buffer_size=50_000,  # ~250 full episodes; 200,000 learned more slowly (more stale early data)
        minibatch_size=512,  # one step of 512 per update: half the work of the 2 x 256 tried first
        learning_starts=1_000,
        gradient_steps=1,
        target_update_period=50,  # with 250 the values took too long to propagate (Q stayed far below its target)
        # Horizon ~50 steps (the cart drifts off the track in ~60); 0.99, otherwise alike,
        # learned on 1 of 5 seeds.
        gamma=0.98,
        reward_scale=0.02,  # = 1 - gamma: Q-values in [0, 1]; unscaled (up to 1/(1-gamma)) the ReLU2 units saturated
        epsilon_start=1.0,
        epsilon_end=0.05,
        epsilon_decay_steps=20_000,  # early episodes are ~20 steps: 50,000 spent ~2000 episodes near-random
        huber_delta=1.0,  # TD errors of values in [0, 1] stay within it: squared error in effect
        optimizer="adam",  # SGD at 0.3-3 did not learn from the exponential start (as in the tuned PPO preset)
        max_grad_norm=10.0,  # a guard (Stable-Baselines3's DQN value)
        double_dqn=True,  # van Hasselt et al. 2016: no upward bias from the max in the targets
        anneal_lr=False,  # annealing over the run froze seeds that start late before they learned
        dueling=True,  # a non-negative network cannot learn plain DQN's Q-values here (nnrl.agents.dqn)
    ),
    actor_lr=3e-4,  # Adam, the non-negative advantage stream: 1e-3 erratic, 1e-4 too slow for 3000 episodes
    critic_lr=1e-3,  # Adam, the unconstrained value stream
    exponential_rate=30.0,  # initial weights of mean 1/30; 100 (the paper's) barely learned, 10 and 30 alike
)

PRESETS: dict[str, Preset] = {p.name: p for p in (PAPER_PRESET, DEEPBOTS_PRESET, VECTORISED_PRESET, TUNED_PRESET,
                                                  DQN_PRESET)}
