"""A second environment, from outside nnrl: a 1-D point mass kept on a track (tests/test_env_seam.py).

What a user adds for a new env, and all of it: the env (Brax's ``Env`` interface, discrete
actions) and one ``register_env`` call. Importing this module registers it as ``point-mass``.

The mass starts near the centre; each action pushes it left or right for one step of
``DT`` seconds. It earns 1 per step while it stays within ``TRACK`` of the centre, and the
episode ends when it leaves. Its observations, position and velocity, are mapped from
[-TRACK, TRACK] and [-MAX_SPEED, MAX_SPEED] to [0, 1] and clipped, as the cart-pole's are.
"""

from brax.envs.base import Env, State
import jax
import jax.numpy as jnp

from nnrl.settings.envs import EnvConfig, EnvSpec, register_env

NAME = "point-mass"
DT = 0.1  # seconds per step
PUSH = 1.0  # m/s^2, either way
TRACK = 1.0  # m: the episode ends beyond it
MAX_SPEED = 1.0  # m/s, the observation's range
EPISODE_LENGTH = 20


class PointMass(Env):
  """A point mass on a track: reset(key [2]) and step(state, action int32 []), no batch axis."""

  episode_length = EPISODE_LENGTH

  def __init__(self, reset_noise: float = 0.3):
    self.reset_noise = float(reset_noise)

  @property
  def observation_size(self) -> int:
    return 2

  @property
  def action_size(self) -> int:
    return 2

  @property
  def backend(self) -> str:
    return "jax"

  @property
  def dt(self) -> float:
    return DT

  def _observe(self, position, velocity):
    raw = jnp.stack([position / TRACK, velocity / MAX_SPEED])
    return jnp.clip(0.5 + 0.5 * raw, 0.0, 1.0).astype(jnp.float32)

  def reset(self, rng: jax.Array) -> State:
    position, velocity = jax.random.uniform(rng, (2,), minval=-self.reset_noise, maxval=self.reset_noise)
    zero = jnp.zeros((), jnp.float32)
    return State(pipeline_state=jnp.stack([position, velocity]), obs=self._observe(position, velocity),
                 reward=zero, done=zero)

  def step(self, state: State, action: jax.Array) -> State:
    position, velocity = state.pipeline_state[0], state.pipeline_state[1]
    velocity = velocity + jnp.where(action == 0, PUSH, -PUSH) * DT
    position = position + velocity * DT
    return state.replace(pipeline_state=jnp.stack([position, velocity]), obs=self._observe(position, velocity),
                         reward=jnp.ones((), jnp.float32), done=(jnp.abs(position) > TRACK).astype(jnp.float32))


SPEC = EnvSpec(
    name=NAME,
    make=PointMass,
    defaults=EnvConfig(name=NAME, episode_length=EPISODE_LENGTH, reset_noise=0.3),
    settings=("reset_noise",),
    observation_names=("position", "velocity"),
    action_names=("push right", "push left"),
    figure_states={"right of centre, moving right": (0.7, 0.7), "left of centre, moving left": (0.3, 0.3)},
    description="a 1-D point mass kept on a track (a test's env)",
)
register_env(SPEC)
