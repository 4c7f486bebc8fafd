"""The wheeled cart-pole as a Gymnasium env on MuJoCo's C library (``mujoco``, not MJX).

For users of a PyTorch (or any NumPy-based) stack: the same MJCF, observations, start noise,
termination and 195-step limit as `nnrl.envs.WheeledCartPole`, stepped one env at a time from
Python, as the paper's Webots supervisor did. Importing this module registers it::

  import gymnasium
  import nnrl.envs.gymnasium_env  # registers nnrl/WheeledCartPole-v0
  env = gymnasium.make("nnrl/WheeledCartPole-v0")  # kwargs: model, reset_noise, observation_range
  # or, without the import: gymnasium.make("nnrl.envs.gymnasium_env:nnrl/WheeledCartPole-v0")

* Actions: ``Discrete(2)``, 0 forward (every wheel +5 rad/s), 1 backward, for 32 ms.
* Observations: float32 [4] (cart position, cart velocity, pole angle, pole angular velocity)
  mapped as the MJX env maps them (`nnrl.envs.wheeled_cartpole`): [0, 1] clipped
  (``observation_range="unit"``) or [-1, 1] with the cart position unclipped ("symmetric").
* Reward 1.0 a step; ``terminated`` when the pole passes 15 degrees or the cart leaves
  +-0.39 m; ``truncated`` at 195 steps, by Gymnasium's ``TimeLimit`` (registered
  ``max_episode_steps``), as the MJX env leaves its limit to `nnrl.envs.wrap_for_training`.
* Start: the rest state plus U(-reset_noise, reset_noise) on the four observed quantities,
  drawn from the env's ``np_random`` (seeded by ``reset(seed=...)``): the same distribution
  as the MJX env's, not the same numbers. `WheeledCartPoleEnv.set_state` starts from a given
  state instead (e.g. one taken from the MJX env).

The physics is MuJoCo C in float64 where MJX computes in float32; over 100 physics steps
(50 actions) the two agree to 2e-3 in qpos and 2e-2 in qvel (tests/test_gymnasium_env.py).
No rendering (``render_mode`` must be None): `nnrl.render` draws trained agents.
"""

from __future__ import annotations

from typing import Any

import gymnasium
from gymnasium import spaces
import mujoco
import numpy as np

from nnrl.envs import wheeled_cartpole as wc

ENV_ID = "nnrl/WheeledCartPole-v0"


class WheeledCartPoleEnv(gymnasium.Env):
  """The wheeled cart-pole on MuJoCo C, one env, Gymnasium's API (see module docstring).

  Attributes:
    mj_model, data: the MuJoCo C model and its state (``data.qpos`` [nq], ``data.qvel`` [nv]).
    n_substeps: physics steps per 32 ms control step.
    rest_qpos: float [nq], the upright rest state.
  """

  metadata = {"render_modes": []}

  def __init__(self, model: str = "rolling", xml_path: str | None = None, reset_noise: float = 0.05,
               observation_range: str = "unit", render_mode: str | None = None):
    """Loads the MJCF.

    Args:
      model, xml_path, reset_noise, observation_range: as `nnrl.envs.WheeledCartPole`.
      render_mode: must be None (this env draws nothing).

    Raises:
      ValueError: a render mode, or what `nnrl.envs.WheeledCartPole` rejects.
    """
    if render_mode is not None:
      raise ValueError(f"render_mode {render_mode!r}: {type(self).__name__} draws nothing; use None "
                       "(videos of trained agents: python -m nnrl.render)")
    wc.check_observation_range(observation_range)
    self.render_mode = render_mode
    self.observation_range = observation_range
    self.reset_noise = float(reset_noise)
    self.mj_model = wc.load_mj_model(xml_path if xml_path is not None else wc.default_xml_path(model))
    self.data = mujoco.MjData(self.mj_model)
    self.n_substeps = max(1, round(wc.CONTROL_DT / self.mj_model.opt.timestep))
    self.metadata = {**self.metadata, "render_fps": 1.0 / (self.n_substeps * self.mj_model.opt.timestep)}
    self._cart_qpos, self._cart_dof = wc.joint_addresses(self.mj_model, wc.CART_JOINT)
    self._pole_qpos, self._pole_dof = wc.joint_addresses(self.mj_model, wc.POLE_JOINT)
    self._wheel_dofs = wc.wheel_dofs(self.mj_model)
    self.rest_qpos = wc.settled_rest_qpos(self.mj_model)
    self._observation_scale = 0.5 / np.asarray(wc.OBSERVATION_RANGES)

    self.action_space = spaces.Discrete(len(wc.ACTION_NAMES))
    if observation_range == "symmetric":
      high = np.array([np.inf, 1.0, 1.0, 1.0], dtype=np.float32)  # the cart position is not clipped
      self.observation_space = spaces.Box(-high, high, dtype=np.float32)
    else:
      self.observation_space = spaces.Box(0.0, 1.0, (len(wc.OBSERVATION_NAMES),), dtype=np.float32)

  def _observe(self) -> np.ndarray:
    raw = np.array([self.data.qpos[self._cart_qpos], self.data.qvel[self._cart_dof],
                    self.data.qpos[self._pole_qpos], self.data.qvel[self._pole_dof]])
    if self.observation_range == "symmetric":
      scaled = raw * (2.0 * self._observation_scale)
      observation = np.clip(scaled, -1.0, 1.0)
      observation[0] = scaled[0]  # the cart position: not clipped (Deepbots)
      return observation.astype(np.float32)
    return np.clip(0.5 + raw * self._observation_scale, 0.0, 1.0).astype(np.float32)

  def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """Puts the physics in state (qpos [nq], qvel [nv]) with no control; returns its observation."""
    mujoco.mj_resetData(self.mj_model, self.data)
    self.data.qpos[:] = qpos
    self.data.qvel[:] = qvel
    mujoco.mj_forward(self.mj_model, self.data)
    return self._observe()

  def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
            ) -> tuple[np.ndarray, dict[str, Any]]:
    """Starts an episode near upright rest (module docstring); ``options`` is unused."""
    super().reset(seed=seed)
    cart_x, cart_v, pole_angle, pole_v = self.np_random.uniform(-self.reset_noise, self.reset_noise, 4)
    qpos = self.rest_qpos.copy()
    qpos[self._cart_qpos] += cart_x
    qpos[self._pole_qpos] += pole_angle
    qvel = np.zeros(self.mj_model.nv)
    qvel[self._cart_dof], qvel[self._pole_dof] = cart_v, pole_v
    qvel[self._wheel_dofs] = cart_v / wc.WHEEL_RADIUS  # wheels rolling with the cart
    return self.set_state(qpos, qvel), {}

  def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
    """Applies one discrete action (0 forward / 1 backward) for 32 ms."""
    if not self.action_space.contains(action):
      raise ValueError(f"action {action!r}: {type(self).__name__}.step takes one discrete action, "
                       f"0 ({wc.ACTION_NAMES[0]}) or 1 ({wc.ACTION_NAMES[1]})")
    self.data.ctrl[:] = wc.WHEEL_SPEED if int(action) == 0 else -wc.WHEEL_SPEED
    mujoco.mj_step(self.mj_model, self.data, nstep=self.n_substeps)
    terminated = bool(abs(self.data.qpos[self._pole_qpos]) > wc.MAX_POLE_ANGLE
                      or abs(self.data.qpos[self._cart_qpos]) > wc.MAX_CART_POSITION)
    return self._observe(), 1.0, terminated, False, {}


if ENV_ID not in gymnasium.registry:
  gymnasium.register(id=ENV_ID, entry_point=f"{__name__}:WheeledCartPoleEnv",
                     max_episode_steps=wc.EPISODE_LENGTH)
