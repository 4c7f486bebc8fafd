"""The wheeled cart-pole drawn by matplotlib: a video's scene where no OpenGL backend works.

``WheeledCartPole.sketch(height, width)`` gives a :class:`CartPoleSketch` of its model (the
track, the wheels and the joints are the env's to name), which the videos
(``nnrl.video.scene.scene_frames``) use in place of MuJoCo's renderer when neither EGL nor OSMesa
works here.
"""

from __future__ import annotations

import numpy as np


class CartPoleSketch:
  """A side view of the cart-pole drawn by matplotlib from the state: the scene without OpenGL.

  The cart, its wheels, the pole at its angle, the track and its limits, in a view that
  follows the cart as `WheeledCartPole.tracking_camera` does. One figure is drawn for all
  frames, its artists moved.
  """

  VIEW_WIDTH = 1.8  # metres of track in view, as the tracking camera

  def __init__(self, model, height: int, width: int, *, cart_joint: str, pole_joint: str,
               wheel_radius: float, track_limit: float):
    """``model``: the env's ``mujoco.MjModel``; the joints, the wheels' radius (m) and the
    track's half-length (m) are the env's (``WheeledCartPole.sketch``)."""
    import mujoco
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Polygon, Rectangle

    ident = lambda kind, name: mujoco.mj_name2id(model, kind, name)
    self._cart = int(model.jnt_qposadr[ident(mujoco.mjtObj.mjOBJ_JOINT, cart_joint)])
    self._pole = int(model.jnt_qposadr[ident(mujoco.mjtObj.mjOBJ_JOINT, pole_joint)])
    chassis, pole = ident(mujoco.mjtObj.mjOBJ_GEOM, "chassis"), ident(mujoco.mjtObj.mjOBJ_GEOM, "pole")
    # The shipped models' sizes; a custom MJCF without these geoms gets them too.
    self._half_length, half_height = model.geom_size[chassis, [0, 2]] if chassis >= 0 else (0.1, 0.025)
    self._pole_length = 2 * model.geom_size[pole, 2] if pole >= 0 else 1.0
    cart_body, pole_body = (ident(mujoco.mjtObj.mjOBJ_BODY, name) for name in ("cart", "pole"))
    # The cart's origin is on the wheel axles; the pole's hinge is above it.
    self._axle = model.body_pos[cart_body, 2] if cart_body >= 0 else wheel_radius
    self._hinge = self._axle + (model.body_pos[pole_body, 2] if pole_body >= 0 else 0.03)
    self._wheel_offsets = (-0.06, 0.06)

    self._figure = Figure(figsize=(width / 100, height / 100), dpi=100, facecolor="#dde3ea")
    self._canvas = FigureCanvasAgg(self._figure)
    ax = self._axes = self._figure.add_axes((0, 0, 1, 1))
    ax.set_facecolor("#dde3ea")
    ax.axis("off")
    self._view_height = self.VIEW_WIDTH * height / width
    ax.set_ylim(-0.25 * self._view_height, 0.75 * self._view_height)
    ax.add_patch(Rectangle((-10, -10), 20, 10, color="#b5b5b5"))  # the floor
    ax.add_patch(Rectangle((-track_limit, -0.012), 2 * track_limit, 0.012, color="#4d4d52"))
    for side in (-1, 1):
      ax.add_patch(Rectangle((side * track_limit - 0.008, 0), 0.016, 0.16, color="#d91a1a"))
    self._body = ax.add_patch(Rectangle((0, 0), 2 * self._half_length, 2 * half_height, color="#3366cc"))
    self._half_height = half_height
    self._wheels = [ax.add_patch(Circle((0, 0), wheel_radius, color="#555a66")) for _ in self._wheel_offsets]
    self._pole_patch = ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, color="#e6801a"))
    self._tip = ax.add_patch(Circle((0, 0), 0.012, color="#e61a1a"))
    ax.text(0.02, 0.97, "matplotlib drawing (no OpenGL)", transform=ax.transAxes, fontsize=7,
            color="0.35", va="top")

  def frame(self, qpos: np.ndarray) -> np.ndarray:
    """One state's drawing, uint8 [height, width, 3]."""
    x, angle = float(qpos[self._cart]), float(qpos[self._pole])
    self._axes.set_xlim(x - self.VIEW_WIDTH / 2, x + self.VIEW_WIDTH / 2)
    self._body.set_xy((x - self._half_length, self._axle - self._half_height))
    for wheel, offset in zip(self._wheels, self._wheel_offsets):
      wheel.set_center((x + offset, self._axle))
    # A positive angle leans the tip toward +x (the env's convention).
    along = np.array([np.sin(angle), np.cos(angle)])
    across = np.array([along[1], -along[0]]) * 0.01
    base = np.array([x, self._hinge])
    tip = base + self._pole_length * along
    self._pole_patch.set_xy([base - across, base + across, tip + across, tip - across])
    self._tip.set_center(tip)
    self._canvas.draw()
    return np.asarray(self._canvas.buffer_rgba())[..., :3].copy()
