<!-- Wheeled cart-pole with wheel-floor friction contacts (Deepbots/Webots cart-pole world).

Cart box 0.2 x 0.08 x 0.05 m, 2 kg, origin 0.04 m above the floor; four wheels (cylinders
r 0.04 m, width 0.02 m, 0.1 kg) at +-0.06 m along travel and +-0.05 m across, each on a
hinge driven by a velocity servo (ctrl = wheel speed in rad/s, +-10 rad/s); a 1 m pole
(0.02 x 0.02 m, 0.2 kg) with a tip sphere (r 0.01 m, 0.02 kg) on a free hinge 0.03 m above
the cart origin with +-1.3 rad stops.

The real cart only travels along x and never yaws, pitches or rolls, so the cart has a
slide joint along x plus a vertical slide (so that its weight loads the wheels and the
friction the wheels can transmit is mu * N). Tuned for MJX: only the four explicit
wheel-floor pairs collide (plane-cylinder), contype/conaffinity 0 elsewhere, few solver
iterations, eulerdamp off (no joint damping to integrate implicitly).

Wheel torque cap: the Webots motors have maxTorque 10 N m, but there friction (mu = 1, the
Webots default) is what limits traction: about mu * m_total * g / 4 = 6.4 N per wheel, i.e.
0.26 N m. In MuJoCo's soft contact model a 10 N m servo that spins a wheel against the floor
makes the solver raise the normal force along with the friction force, and the cart hops
(vertical speeds up to 0.7 m/s, then flies at 0.66 m/s). Capping each servo at 0.25 N m, just
under what friction can transmit, gives the same friction-limited traction (25 N on the
cart, about 9.5 m/s^2) without the artefact.
-->
<mujoco model="wheeled_cartpole">
  <compiler angle="radian" autolimits="true"/>
  <!-- 2 ms, 16 substeps per 32 ms control step: within 0.0015 m / 0.015 rad of a 0.5 ms
       reference over an episode (4 ms drifts 0.1 rad). Euler, not implicitfast: MJX's
       implicit integrator keeps a servo's damping derivative while its torque is clamped
       (MuJoCo C drops it), so MJX and C would disagree whenever a wheel is torque-limited.
       4 solver iterations / 8 line-search iterations match 100 / 50; 2 / 4 do not. -->
  <option timestep="0.002" integrator="Euler" jacobian="dense" iterations="4" ls_iterations="8" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0" friction="1 0.005 0.0001"/>
    <default class="wheel">
      <!-- Cylinder axis along y (across travel): euler rotates z onto y. -->
      <geom type="cylinder" size="0.04 0.01" euler="1.5707963 0 0" mass="0.1" rgba="0.1 0.1 0.1 1"/>
      <joint type="hinge" axis="0 1 0"/>
      <!-- Webots motor: velocity control, maxVelocity 10 rad/s; torque cap explained above. -->
      <velocity kv="0.05" ctrlrange="-10 10" forcerange="-0.25 0.25"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="2 1 0.1" rgba="0.8 0.8 0.8 1"/>
    <body name="cart" pos="0 0 0.04">
      <joint name="cart_x" type="slide" axis="1 0 0"/>
      <joint name="cart_z" type="slide" axis="0 0 1"/>
      <geom name="chassis" type="box" size="0.1 0.04 0.025" mass="2" rgba="0.2 0.4 0.8 1"/>
      <body name="wheel_fl" pos="0.06 0.05 0"><joint name="wheel_fl" class="wheel"/><geom name="wheel_fl" class="wheel"/></body>
      <body name="wheel_fr" pos="0.06 -0.05 0"><joint name="wheel_fr" class="wheel"/><geom name="wheel_fr" class="wheel"/></body>
      <body name="wheel_rl" pos="-0.06 0.05 0"><joint name="wheel_rl" class="wheel"/><geom name="wheel_rl" class="wheel"/></body>
      <body name="wheel_rr" pos="-0.06 -0.05 0"><joint name="wheel_rr" class="wheel"/><geom name="wheel_rr" class="wheel"/></body>
      <!-- Positive angle leans the tip toward +x. -->
      <body name="pole" pos="0 0 0.03">
        <joint name="pole_hinge" type="hinge" axis="0 1 0" range="-1.3 1.3"/>
        <geom name="pole" type="box" size="0.01 0.01 0.5" pos="0 0 0.5" mass="0.2" rgba="0.9 0.5 0.1 1"/>
        <geom name="tip" type="sphere" size="0.01" pos="0 0 1.0" mass="0.02" rgba="0.9 0.1 0.1 1"/>
      </body>
    </body>
  </worldbody>

  <contact>
    <pair geom1="floor" geom2="wheel_fl" condim="3"/>
    <pair geom1="floor" geom2="wheel_fr" condim="3"/>
    <pair geom1="floor" geom2="wheel_rl" condim="3"/>
    <pair geom1="floor" geom2="wheel_rr" condim="3"/>
  </contact>

  <actuator>
    <velocity name="wheel_fl" joint="wheel_fl" class="wheel"/>
    <velocity name="wheel_fr" joint="wheel_fr" class="wheel"/>
    <velocity name="wheel_rl" joint="wheel_rl" class="wheel"/>
    <velocity name="wheel_rr" joint="wheel_rr" class="wheel"/>
  </actuator>
</mujoco>
