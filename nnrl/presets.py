"""Named training presets: the paper's protocol, and settings tuned on it.

Every choice the paper leaves open is written down here with its reason.
"""

import dataclasses

from nnrl.ppo import HParams, PPOConfig


@dataclasses.dataclass(frozen=True)
class Preset:
  """A complete training recipe.

  Attributes:
    name: the name used by ``--preset``.
    description: one line.
    ppo: the static PPO settings.
    actor_lr, critic_lr: learning rates (traced: a sweep varies them).
    exponential_rate: rate of the actor's exponential initialiser (asga).
  """

  name: str
  description: str
  ppo: PPOConfig
  actor_lr: float
  critic_lr: float
  exponential_rate: float = 100.0

  def hparams(self) -> HParams:
    return HParams.create(self.actor_lr, self.critic_lr, self.exponential_rate)


PAPER = Preset(
    name="paper",
    description="the paper's protocol: 10^4 episodes, actor SGD 0.1, critic SGD 0.003, 5 epochs, minibatches of 8",
    ppo=PPOConfig(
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
        episodes=10_000,
        episode_length=195,
        updates_per_chunk=10,
    ),
    actor_lr=0.1,
    critic_lr=0.003,
    exponential_rate=100.0,
)

TUNED = Preset(
    name="tuned",
    description="tuned on the paper's task: Adam inside ASGA, larger minibatches, annealed learning rates",
    ppo=PPOConfig(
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
        episode_length=195,
        updates_per_chunk=10,
    ),
    actor_lr=0.01,
    critic_lr=0.005,
    # Larger initial weights (mean 0.1) than the paper's rate 100 learn faster.
    exponential_rate=10.0,
)

PRESETS: dict[str, Preset] = {p.name: p for p in (PAPER, TUNED)}
