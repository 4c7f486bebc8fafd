"""The environments a run may name: one registry entry each, and the env settings a plan records.

A run trains in the env its plan's :class:`EnvConfig` names (``--env``, default
``wheeled-cartpole``). Everything the trainer and the readers of a run ask of an env that is
not the env's own step and reset is written in its :class:`EnvSpec` here: which settings it
takes and their defaults, its time limit, the names of its observations and actions, and the
constructed states that explain draws (the paper's Figure 2). So the runner, ``TrainedRun``,
explain, diagnose and the videos build the env the same way (:func:`make_env`), and a second
env is a module and one :func:`register_env` call, not edits through nnrl
(tests/test_env_seam.py trains one).

Plain data: an entry names its class by import path (``"module:attribute"``), imported when an
env is first built, so the command line checks ``--env`` and its settings without loading JAX
or MuJoCo (issue 29).
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping
from typing import Any

# The settings of an env that a run can set, in the order a run folder records them
# (config.json's plan.env); which of them an env takes is its EnvSpec's ``settings``.
ENV_SETTINGS = ("model", "xml_path", "reset_noise", "observation_range")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  """The env a run trains in, as its plan holds it and its run folder records it.

  Attributes:
    name: the registry's name of the env (:data:`ENVS`).
    episode_length: the time limit, in control steps: the agents truncate episodes there, and
      evaluation, explain and the videos roll out at most this many.
    model, xml_path, reset_noise, observation_range: the env's settings (:data:`ENV_SETTINGS`);
      None where the env does not take one.
  """

  name: str
  episode_length: int
  model: str | None = None
  xml_path: str | None = None
  reset_noise: float | None = None
  observation_range: str | None = None

  def settings(self) -> dict[str, Any]:
    """The keyword arguments the env's class is built with: the settings that are set, in order."""
    return {name: getattr(self, name) for name in ENV_SETTINGS if getattr(self, name) is not None}


@dataclasses.dataclass(frozen=True)
class EnvSpec:
  """What nnrl knows of one env, besides its own ``reset`` and ``step``.

  Attributes:
    name: ``--env``'s name for it.
    make: the env's class (or any callable taking its settings as keywords), or its import path
      ``"module:attribute"``. It returns a Brax-style unbatched env: ``reset(key)``,
      ``step(state, action int32 [])``, ``observation_size``, ``action_size`` (discrete actions),
      ``dt``.
    defaults: its settings when a run gives none, and its time limit.
    settings: which of :data:`ENV_SETTINGS` it takes (``make``'s keywords).
    choices: the allowed values of a setting that has a fixed set of them.
    observation_names, action_names: what figures, tables and the video panel call each input
      and each action.
    figure_states: constructed states (label: observation) whose parts explain draws, as the
      paper's Figure 2 draws two for the cart-pole; empty for none.
    reward_per_step: the reward of every step an episode lasts (the cart-pole's +1), so that an
      episode that reaches the time limit has the highest return (:meth:`max_return`); None for
      an env whose rewards vary.
    description: one line for ``--help``.
  """

  name: str
  make: str | Callable[..., Any]
  defaults: EnvConfig
  settings: tuple[str, ...]
  observation_names: tuple[str, ...]
  action_names: tuple[str, ...]
  choices: Mapping[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)
  figure_states: Mapping[str, tuple[float, ...]] = dataclasses.field(default_factory=dict)
  reward_per_step: float | None = 1.0
  description: str = ""

  def __post_init__(self):
    unknown = [name for name in self.settings if name not in ENV_SETTINGS]
    if unknown:
      raise ValueError(f"env {self.name!r}: unknown setting {unknown[0]!r}; the settings are {', '.join(ENV_SETTINGS)}")
    if self.defaults.name != self.name:
      raise ValueError(f"env {self.name!r}: its defaults name env {self.defaults.name!r}")
    for label, state in self.figure_states.items():
      if len(state) != len(self.observation_names):
        raise ValueError(f"env {self.name!r}: figure state {label!r} has {len(state)} values, "
                         f"not one per observation ({len(self.observation_names)})")

  def max_return(self, episode_length: int) -> float | None:
    """The highest return of an episode at most ``episode_length`` steps long; None if the rewards vary."""
    return None if self.reward_per_step is None else self.reward_per_step * episode_length

  def factory(self) -> Callable[..., Any]:
    """``make``, imported if it is a path."""
    if callable(self.make):
      return self.make
    module, _, attribute = self.make.partition(":")
    return getattr(importlib.import_module(module), attribute)


# The Deepbots wheeled cart-pole (nnrl.envs.wheeled_cartpole, whose WheeledCartPole has the
# same defaults and choices: tests/test_env_seam.py checks that they agree).
WHEELED_CARTPOLE = EnvSpec(
    name="wheeled-cartpole",
    make="nnrl.envs.wheeled_cartpole:WheeledCartPole",
    defaults=EnvConfig(
        name="wheeled-cartpole",
        episode_length=195,  # the Deepbots supervisor ends an episode at 195 steps (a truncation)
        model="rolling",
        reset_noise=0.05,  # as classic gym CartPole
        observation_range="unit",  # [0, 1], the paper's
    ),
    settings=ENV_SETTINGS,
    choices={"model": ("rolling", "contact"), "observation_range": ("unit", "symmetric")},
    observation_names=("cart position", "cart velocity", "pole angle", "pole angular velocity"),
    action_names=("forward", "backward"),
    # The paper's Figure 2, in [0, 1]: the cart centred and still, the pole leaning 0.3 of the
    # range (about 0.14 rad) to one side and turning that way at 0.3 of the range (0.9 rad/s).
    figure_states={"pole falling to the front": (0.5, 0.5, 0.8, 0.8),
                   "pole falling to the rear": (0.5, 0.5, 0.2, 0.2)},
    description="the Deepbots wheeled cart-pole the paper trained on, in MJX",
)

ENVS: dict[str, EnvSpec] = {WHEELED_CARTPOLE.name: WHEELED_CARTPOLE}
DEFAULT_ENV = WHEELED_CARTPOLE.name


def register_env(spec: EnvSpec) -> None:
  """Adds ``spec`` to :data:`ENVS` (a run may then name it with ``--env``); ValueError if its name is taken."""
  if spec.name in ENVS and ENVS[spec.name] is not spec:
    raise ValueError(f"an env named {spec.name!r} is registered already")
  ENVS[spec.name] = spec


def env_spec(name: str) -> EnvSpec:
  """The registered env ``name``; ValueError naming the ones there are."""
  if name not in ENVS:
    raise ValueError(f"unknown env {name!r}: choose from {', '.join(ENVS)}")
  return ENVS[name]


def make_env(config: EnvConfig):
  """The unbatched env ``config`` describes, built by its registry entry (``ValueError`` if it rejects a setting)."""
  spec = env_spec(config.name)
  return spec.factory()(**{k: v for k, v in config.settings().items() if k in spec.settings})
