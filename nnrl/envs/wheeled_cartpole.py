"""The Deepbots wheeled cart-pole as a pure, jittable MJX environment.

The world is the Webots cart-pole the paper trained on (deepbots-tutorials, robotSupervisorSchemeTutorial/
full_project/worlds/cartpole_world.wbt; the MJCF files say what they keep of it): a 2 kg cart on
four velocity-controlled wheels balancing a free 1 m pole. Two MJCF models ship in
`nnrl.mjcf`:

* ``"rolling"`` (default, ``wheeled_cartpole_rolling.xml``): wheels that roll without
  slipping. One velocity actuator on the cart's slide joint (gear 1 / wheel radius, so its
  control is the wheel speed in rad/s) whose force limit is the traction friction allows.
  Two dofs, no contacts or constraints: cheap in MJX.
* ``"contact"`` (``wheeled_cartpole.xml``): four wheel hinges with velocity servos that move
  the cart through wheel-floor friction contacts. Faithful, several times slower in MJX.

Interface (one env, no batch axis; see `nnrl.envs.wrap_for_training` for the batched,
time-limited, auto-resetting version a trainer uses):

* ``reset(key [2] uint32) -> State``; ``step(State, action int32 []) -> State``.
* Actions: ``action_size`` (2) is the number of discrete actions, not a continuous action
  dimension as in Brax's own envs: one integer per env, 0 = forward (every wheel +5 rad/s,
  the cart moves toward +x), 1 = backward (-5 rad/s); anything else (a float, a vector) is a
  ``ValueError`` while tracing. One action lasts 32 ms (``n_substeps`` physics steps in a
  ``lax.scan``). Brax's PPO trains on it with `nnrl.envs.brax_interop`'s categorical policy.
* ``State.obs`` float32 [4] = (cart position, cart velocity, pole angle, pole angular
  velocity), each mapped linearly from [-range, +range] (`OBSERVATION_RANGES`: 0.4 m,
  0.2 m/s, 0.23 rad, 1.5 rad/s) to [0, 1] and clipped; 0.5 is centred / upright / still
  (the paper's range, ``observation_range="unit"``). With ``observation_range="symmetric"``
  each is mapped to [-1, 1] instead, as the Deepbots supervisor does, and, as there, the cart
  position is not clipped (it reaches about +-0.98 before the episode ends at +-0.39 m); 0 is
  centred / upright / still. A positive pole angle leans the tip toward +x.
* ``State.reward`` float32 [] = 1.0 every step; ``State.done`` float32 [] = termination only:
  |pole angle| > 15 degrees (0.2618 rad) or |cart position| > 0.39 m. The 195-step limit
  (`EPISODE_LENGTH`) is a truncation applied by the wrapper.
* Start state: the upright rest state plus independent U(-reset_noise, +reset_noise)
  perturbations (default 0.05, as classic gym CartPole) of cart position (m), cart velocity
  (m/s), pole angle (rad) and pole angular velocity (rad/s). In the contact model the wheel
  speeds are set to roll with the perturbed cart velocity.
"""

from __future__ import annotations

from collections.abc import Callable
import copy
import hashlib
import importlib.resources
import os
import pathlib

from brax.envs.base import Env, State
import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx
import numpy as np

OBSERVATION_NAMES = ("cart position", "cart velocity", "pole angle", "pole angular velocity")
ACTION_NAMES = ("forward", "backward")
# Half-widths of the observation ranges, in the order of OBSERVATION_NAMES (m, m/s, rad, rad/s).
OBSERVATION_RANGES = (0.4, 0.2, 0.23, 1.5)
# What the observations are mapped to: "unit" [0, 1] (the paper), "symmetric" [-1, 1] (Deepbots).
OBSERVATION_RANGE_CHOICES = ("unit", "symmetric")

CONTROL_DT = 0.032  # Webots basicTimeStep: one action per 32 ms.
WHEEL_SPEED = 5.0  # rad/s commanded on every wheel; about 0.2 m/s at radius 0.04 m.
MAX_POLE_ANGLE = 0.2618  # 15 degrees.
MAX_CART_POSITION = 0.39
EPISODE_LENGTH = 195  # control steps; the Deepbots supervisor ends an episode there (a truncation)

MODEL_FILES = {"rolling": "wheeled_cartpole_rolling.xml", "contact": "wheeled_cartpole.xml"}
CART_JOINT, POLE_JOINT = "cart_x", "pole_hinge"
# Optional joints: the contact model's vertical slide and wheel hinges.
CART_HEIGHT_JOINT = "cart_z"
WHEEL_JOINTS = ("wheel_fl", "wheel_fr", "wheel_rl", "wheel_rr")
WHEEL_RADIUS = 0.04


def default_xml_path(model: str) -> str:
  """Returns the path of the shipped MJCF file for ``model`` ("rolling" or "contact")."""
  if model not in MODEL_FILES:
    raise ValueError(f"unknown model {model!r}; expected one of {sorted(MODEL_FILES)}")
  try:
    mjcf_dir = importlib.resources.files("nnrl.mjcf")
  except ModuleNotFoundError:
    # Source checkout on PYTHONPATH without `pip install`: nnrl.mjcf is only mapped onto
    # the top-level mjcf/ folder by the installed package, so find that folder directly.
    mjcf_dir = pathlib.Path(__file__).resolve().parents[2] / "mjcf"
  return str(mjcf_dir / MODEL_FILES[model])


def load_mj_model(xml_path: str) -> mujoco.MjModel:
  """Loads an MJCF file, raising a one-line ``ValueError`` naming the file on failure."""
  if not os.path.isfile(xml_path):
    raise ValueError(f"{xml_path}: MJCF file not found")
  try:
    mj_model = mujoco.MjModel.from_xml_path(xml_path)
  except Exception as error:  # mujoco raises a bare ValueError with a multi-line message.
    first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    raise ValueError(f"{xml_path}: malformed MJCF: {first_line}") from None
  missing = [
      name for name in (CART_JOINT, POLE_JOINT)
      if mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, name) < 0
  ]
  if missing:
    raise ValueError(f"{xml_path}: model has no joint named {', '.join(map(repr, missing))}")
  if mj_model.nu == 0:
    raise ValueError(f"{xml_path}: model has no actuators (needs wheel-speed velocity actuators)")
  return mj_model


def check_observation_range(observation_range: str) -> None:
  """Raises a one-line ``ValueError`` unless ``observation_range`` is one of `OBSERVATION_RANGE_CHOICES`."""
  if observation_range not in OBSERVATION_RANGE_CHOICES:
    raise ValueError(f"observation range {observation_range!r} is not one of {', '.join(OBSERVATION_RANGE_CHOICES)}")


def check_action(action: jax.typing.ArrayLike) -> None:
  """Raises a one-line ``ValueError`` unless ``action`` is one integer (or bool) action index."""
  shape, dtype = jnp.shape(action), jnp.result_type(action)
  if shape != () or not (jnp.issubdtype(dtype, jnp.integer) or dtype == jnp.bool_):
    raise ValueError(
        f"action of dtype {dtype} and shape {list(shape)}: WheeledCartPole.step takes one discrete "
        f"action, an integer of shape [] (0 {ACTION_NAMES[0]}, 1 {ACTION_NAMES[1]}; action_size="
        f"{len(ACTION_NAMES)} is the number of actions, not a vector size); vmap step for a batch")


def joint_addresses(mj_model: mujoco.MjModel, name: str) -> tuple[int, int] | None:
  """(qpos address, dof address) of the joint ``name``, or None if the model lacks it."""
  joint_id = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, name)
  if joint_id < 0:
    return None
  return int(mj_model.jnt_qposadr[joint_id]), int(mj_model.jnt_dofadr[joint_id])


def settled_rest_qpos(mj_model: mujoco.MjModel) -> np.ndarray:
  """Upright rest qpos [nq]; with a vertical slide, the height where the wheels rest loaded."""
  rest_qpos = mj_model.qpos0.copy()
  height = joint_addresses(mj_model, CART_HEIGHT_JOINT)
  if height is not None:
    mj_data = mujoco.MjData(mj_model)
    for _ in range(round(0.5 / mj_model.opt.timestep)):
      mujoco.mj_step(mj_model, mj_data)
    rest_qpos[height[0]] = mj_data.qpos[height[0]]
  return rest_qpos


def wheel_dofs(mj_model: mujoco.MjModel) -> np.ndarray:
  """Dof addresses int32 [n] of the wheel hinges the model has (none in the rolling model)."""
  wheels = [joint_addresses(mj_model, name) for name in WHEEL_JOINTS]
  return np.array([dof for _, dof in filter(None, wheels)], dtype=np.int32)


# A step's physics as one jitted function per distinct model in this process, so that MJX's
# Python is traced once (per signature) and every program that steps the env, vmapped or not,
# reuses the jaxpr: a vmapped step traced from Python took ~2 s here every time, and a run
# traced one per method's chunk program, the evaluation's, the explanations' and the video's
# rollouts, and again for every env built (the explanations' own, each test's). Keyed by the
# compiled model's bytes (mj_saveModel), so two envs share it only when their physics are the
# same; the function closes over the first such env's device model. Its arguments are the
# physics state and the action, not the env State, whose info differs with the wrappers
# around the env. XLA inlines the call: the compiled programs compute the same bits
# (tests/test_golden.py).
_PHYSICS_STEPS: dict[str, Callable[[mjx.Data, jax.Array], mjx.Data]] = {}


def _model_digest(mj_model: mujoco.MjModel) -> str:
  buffer = np.zeros(mujoco.mj_sizeModel(mj_model), np.uint8)
  mujoco.mj_saveModel(mj_model, None, buffer)
  return hashlib.sha256(buffer.tobytes()).hexdigest()


class WheeledCartPole(Env):
  """Wheeled cart-pole, two discrete actions, observations in [0, 1] or [-1, 1] (see module docstring).

  Attributes:
    mj_model: the MuJoCo C model (for cross-checks and benchmarks).
    mjx_model: the same model on device, put once here.
    n_substeps: physics steps per 32 ms control step.
    rest_qpos: float [nq], the upright rest state (contact model: wheels settled on the floor).
  """

  def __init__(self, model: str = "rolling", xml_path: str | None = None,
               reset_noise: float = 0.05, observation_range: str = "unit"):
    """Loads the MJCF and puts it on device.

    Args:
      model: "rolling" (contact-free, fast; default) or "contact" (wheel-floor friction).
      xml_path: an MJCF file to use instead of the shipped one for ``model``. It must have
        joints named "cart_x" (slide along x) and "pole_hinge", and velocity actuators whose
        control is the wheel speed in rad/s (all receive the same command).
      reset_noise: half-width of the uniform start-state perturbation (see module docstring).
      observation_range: "unit" ([0, 1], the paper) or "symmetric" ([-1, 1], Deepbots).

    Raises:
      ValueError: unknown model or observation range, missing or malformed file, or missing
        joints/actuators.
    """
    check_observation_range(observation_range)
    self.observation_range = observation_range
    self.model_name = model
    self.xml_path = xml_path if xml_path is not None else default_xml_path(model)
    self.reset_noise = float(reset_noise)
    self.mj_model = load_mj_model(self.xml_path)
    self.n_substeps = max(1, round(CONTROL_DT / self.mj_model.opt.timestep))

    self._cart_qpos, self._cart_dof = joint_addresses(self.mj_model, CART_JOINT)
    self._pole_qpos, self._pole_dof = joint_addresses(self.mj_model, POLE_JOINT)
    self._wheel_dofs = wheel_dofs(self.mj_model)

    self.rest_qpos = settled_rest_qpos(self.mj_model)
    mj_data = mujoco.MjData(self.mj_model)
    mj_data.qpos[:] = self.rest_qpos
    mujoco.mj_forward(self.mj_model, mj_data)
    # This process's own first device: MJX's default, jax.devices()[0], belongs to
    # process 0 when a run spans several hosts, and the others could not read it.
    device = jax.local_devices()[0]
    self.mjx_model = mjx.put_model(self.mj_model, device=device)
    # reset() only swaps qpos/qvel into this template: mjx.step recomputes every derived
    # quantity from them first, so an mjx.forward in reset would be wasted work.
    self._template_data = mjx.put_data(self.mj_model, mj_data, device=device)
    self._observation_scale = 0.5 / np.asarray(OBSERVATION_RANGES, dtype=np.float32)
    model = _model_digest(self.mj_model)
    if model not in _PHYSICS_STEPS:
      _PHYSICS_STEPS[model] = jax.jit(self._physics)
    self._jitted_physics = _PHYSICS_STEPS[model]

  # The time limit a trainer applies (nnrl.agents builds its agents with it unless told otherwise).
  episode_length = EPISODE_LENGTH

  @property
  def observation_size(self) -> int:
    return len(OBSERVATION_NAMES)

  @property
  def action_size(self) -> int:
    """Number of discrete actions."""
    return len(ACTION_NAMES)

  @property
  def backend(self) -> str:
    return "mjx"

  @property
  def dt(self) -> float:
    """Seconds of simulated time per control step."""
    return self.n_substeps * float(self.mj_model.opt.timestep)

  def observe(self, qpos: jax.Array, qvel: jax.Array) -> jax.Array:
    """Normalised observation float32 [4] from qpos [nq] and qvel [nv]."""
    raw = jnp.stack([qpos[self._cart_qpos], qvel[self._cart_dof],
                     qpos[self._pole_qpos], qvel[self._pole_dof]])
    if self.observation_range == "symmetric":
      scaled = raw * (2.0 * self._observation_scale)
      clipped = jnp.clip(scaled, -1.0, 1.0)
      return clipped.at[0].set(scaled[0]).astype(jnp.float32)  # the cart position: not clipped (Deepbots)
    return jnp.clip(0.5 + raw * self._observation_scale, 0.0, 1.0).astype(jnp.float32)

  def terminated(self, qpos: jax.Array) -> jax.Array:
    """float32 [] 1.0 if the pole fell past 15 degrees or the cart left +-0.39 m."""
    fallen = jnp.abs(qpos[self._pole_qpos]) > MAX_POLE_ANGLE
    off_track = jnp.abs(qpos[self._cart_qpos]) > MAX_CART_POSITION
    return (fallen | off_track).astype(jnp.float32)

  def reset(self, rng: jax.Array) -> State:
    """Starts an episode near upright rest. rng: uint32 [2] key."""
    noise = jax.random.uniform(rng, (4,), minval=-self.reset_noise, maxval=self.reset_noise)
    cart_x, cart_v, pole_angle, pole_v = noise[0], noise[1], noise[2], noise[3]
    qpos = jnp.asarray(self.rest_qpos, dtype=jnp.float32)
    qpos = qpos.at[self._cart_qpos].add(cart_x).at[self._pole_qpos].add(pole_angle)
    qvel = jnp.zeros(self.mj_model.nv, dtype=jnp.float32)
    qvel = qvel.at[self._cart_dof].set(cart_v).at[self._pole_dof].set(pole_v)
    # Wheels rolling with the cart: forward cart motion is positive spin about +y.
    qvel = qvel.at[self._wheel_dofs].set(cart_v / WHEEL_RADIUS)
    data = self._template_data.replace(qpos=qpos, qvel=qvel)
    zero = jnp.zeros((), dtype=jnp.float32)
    return State(pipeline_state=data, obs=self.observe(qpos, qvel), reward=zero, done=zero)

  def step(self, state: State, action: jax.Array) -> State:
    """Applies one discrete action (int32 [], 0 forward / 1 backward) for 32 ms.

    Raises:
      ValueError: (while tracing, at no cost to the compiled step) ``action`` is not one
        integer, e.g. a continuous action vector of shape [action_size].
    """
    check_action(action)
    data = self._jitted_physics(state.pipeline_state, action)
    return state.replace(
        pipeline_state=data,
        obs=self.observe(data.qpos, data.qvel),
        reward=jnp.ones((), dtype=jnp.float32),
        done=self.terminated(data.qpos),
    )

  def _physics(self, data: mjx.Data, action: jax.Array) -> mjx.Data:
    """The physics of one step: the wheels' speed set by ``action``, ``n_substeps`` MJX steps."""
    wheel_speed = jnp.where(action == 0, WHEEL_SPEED, -WHEEL_SPEED).astype(jnp.float32)
    data = data.replace(ctrl=jnp.full((self.mj_model.nu,), wheel_speed, dtype=jnp.float32))

    def substep(data, _):
      return mjx.step(self.mjx_model, data), None

    data, _ = jax.lax.scan(substep, data, None, length=self.n_substeps)
    return data

  def render(self, trajectory: np.ndarray, height: int = 240, width: int = 320,
             camera: str | int | mujoco.MjvCamera | None = None,
             scene_option: mujoco.MjvOption | None = None) -> list[np.ndarray]:
    """Draws physics states with MuJoCo's own renderer (as MuJoCo Playground's ``render``).

    Each state's qpos is copied into a host ``mujoco.MjData``, ``mj_forward`` places the
    bodies, and ``mujoco.Renderer`` draws the scene with the track limits marked (see
    `add_scenery`). An OpenGL backend must work in this process (``MUJOCO_GL``;
    `nnrl.video.scene.gl_backend` chooses one headless).

    Args:
      trajectory: qpos [T, nq], e.g. one episode of `nnrl.policy.Trajectory.qpos`.
      height, width: frame size in pixels.
      camera: None for `tracking_camera` (the side view that follows the cart); else an
        MJCF camera's name or id, or a ``mujoco.MjvCamera``.
      scene_option: visualisation options (``mujoco.MjvOption``); None for the defaults.

    Returns:
      T frames, uint8 [height, width, 3].
    """
    model = copy.copy(self.mj_model)  # visual settings only: the physics model stays as loaded
    # The offscreen framebuffer (640 x 480 by default) must hold the frame.
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    # The MJCF's spot light paints a radial gradient on the floor that slides through the
    # frame as the camera follows the cart; lit as by the sun, and without highlights, the
    # floor is even, so consecutive frames differ only where something moved (a GIF of
    # them is 10 times smaller).
    model.light_type[:] = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, height, width)
    try:
      # Shadows are the shadow-map pass, 90% of a frame in software GL (llvmpipe: 46 ms vs
      # 5 ms at 360 x 360); the cart-pole reads as well without them.
      renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
      frames = []
      for qpos in np.asarray(trajectory):
        data.qpos[:] = qpos
        mujoco.mj_forward(model, data)
        view = self.tracking_camera(float(qpos[self._cart_qpos])) if camera is None else camera
        renderer.update_scene(data, camera=view, scene_option=scene_option)
        for i in range(renderer.scene.ngeom):
          if renderer.scene.geoms[i].type == mujoco.mjtGeom.mjGEOM_PLANE:
            renderer.scene.geoms[i].specular = 0.0
        add_scenery(renderer.scene)
        frames.append(renderer.render())
      return frames
    finally:
      renderer.close()

  def sketch(self, height: int, width: int):
    """A matplotlib drawing of this cart-pole's states, for a video where no OpenGL works.

    Returns:
      a ``nnrl.envs.cartpole_sketch.CartPoleSketch``: ``frame(qpos [nq])`` is uint8 [height, width, 3].
    """
    from nnrl.envs.cartpole_sketch import CartPoleSketch  # matplotlib: only for a video
    return CartPoleSketch(self.mj_model, height, width, cart_joint=CART_JOINT, pole_joint=POLE_JOINT,
                          wheel_radius=WHEEL_RADIUS, track_limit=MAX_CART_POSITION)

  def tracking_camera(self, cart_position: float) -> mujoco.MjvCamera:
    """A free camera looking at the cart from the side (+x to the right), at pole-middle height.

    2.2 m away with the default 45 degree field of view, it shows 1.8 m of track: both
    limits stay in view wherever the cart is on the track.
    """
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = (cart_position, 0.0, 0.45)
    camera.distance, camera.azimuth, camera.elevation = 2.2, 90.0, -8.0
    return camera


TRACK_COLOUR = (0.3, 0.3, 0.32, 1.0)
LIMIT_COLOUR = (0.85, 0.1, 0.1, 1.0)
BACKDROP_COLOUR = (0.8, 0.85, 0.92, 1.0)


def add_scenery(scene: mujoco.MjvScene) -> None:
  """Adds visual geoms (no physics) to a scene: the track and a backdrop.

  The track is a dark strip on the floor where the cart's centre may go,
  |x| <= MAX_CART_POSITION, with a red post at each limit. The backdrop is a pale wall at
  the floor's far edge: the model has no skybox, so the sky would render black. Call it
  after ``mjv_updateScene``, which clears the scene's geoms on every frame.
  """
  # Partly self-lit (emission): the light from above barely reaches faces turned to the camera.
  geoms = [((MAX_CART_POSITION, 0.12, 0.001), (0.0, 0.0, 0.001), TRACK_COLOUR, 0.0),
           ((4.0, 0.01, 3.0), (0.0, 1.0, 0.0), BACKDROP_COLOUR, 0.5)]
  geoms += [((0.008, 0.12, 0.08), (side * MAX_CART_POSITION, 0.0, 0.08), LIMIT_COLOUR, 0.4)
            for side in (-1.0, 1.0)]
  for size, pos, rgba, emission in geoms:
    if scene.ngeom >= scene.maxgeom:
      return  # a full scene: the scenery is not worth an error
    geom = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_BOX, np.asarray(size), np.asarray(pos),
                        np.eye(3).ravel(), np.asarray(rgba, np.float32))
    geom.specular, geom.emission = 0.0, emission  # even surfaces: no highlight sliding over them
    scene.ngeom += 1
