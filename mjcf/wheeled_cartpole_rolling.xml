<!-- Wheeled cart-pole, contact-free "rolling" variant (Deepbots/Webots cart-pole world).

The wheels roll without slipping, so the four wheel motors and their floor contacts are
replaced by one velocity actuator on the cart's slide joint. Its gear is 1 / wheel radius
(25 /m): the control is the commanded wheel speed in rad/s, exactly as for the contact
model, and the actuator acts like the four wheel motors lumped together: its force limit,
1 N m, is four times the contact model's per-wheel torque cap of 0.25 N m (25 N of traction,
just under the friction limit mu * m_total * g = 1.0 * 2.62 kg * 9.81 = 25.7 N). The gain
kv = 0.15 (94 N s/m at the cart) was fitted so that cart position and pole angle follow
the contact model under the same actions (tests/test_wheeled_cartpole.py).

Cheap for MJX: two dofs, no contacts, no joint limits (the episode terminates at 0.26 rad,
far from the real 1.3 rad stops, so the stop constraint can never be active inside an
episode), so MJX skips its constraint solver entirely. The wheels are visual geoms welded to
the cart: they add their mass to the cart, and their spin is the motors' business.
-->
<mujoco model="wheeled_cartpole_rolling">
  <compiler angle="radian" autolimits="true"/>
  <!-- 16 ms, two substeps per 32 ms control step: the servo's time constant (28 ms) and the
       1 m pole are slow enough for semi-implicit Euler, the cheapest integrator. Not
       implicitfast: MJX's implicit integrator keeps the servo's damping derivative while
       the force is clamped at forcerange (MuJoCo C drops it), so MJX and C disagree by 2x in
       the friction-limited phase. Measured tracking error vs the contact model: Euler 16 ms
       0.003 m / 0.01 rad; Euler 32 ms 0.08 m / 0.5 rad; RK4 32 ms 0.002 m / 0.01 rad at
       twice the cost. -->
  <option timestep="0.016" integrator="Euler" jacobian="dense">
    <flag contact="disable" constraint="disable" eulerdamp="disable" gravity="enable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0"/>
  </default>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="2 1 0.1" rgba="0.8 0.8 0.8 1"/>
    <!-- Cart origin 0.04 m above the floor (wheel axles at the origin height). -->
    <body name="cart" pos="0 0 0.04">
      <joint name="cart_x" type="slide" axis="1 0 0"/>
      <geom name="chassis" type="box" size="0.1 0.04 0.025" mass="2" rgba="0.2 0.4 0.8 1"/>
      <!-- Cylinder axis along y (across travel): euler rotates z onto y. -->
      <geom name="wheel_fl" type="cylinder" size="0.04 0.01" pos="0.06 0.05 0" euler="1.5707963 0 0" mass="0.1"/>
      <geom name="wheel_fr" type="cylinder" size="0.04 0.01" pos="0.06 -0.05 0" euler="1.5707963 0 0" mass="0.1"/>
      <geom name="wheel_rl" type="cylinder" size="0.04 0.01" pos="-0.06 0.05 0" euler="1.5707963 0 0" mass="0.1"/>
      <geom name="wheel_rr" type="cylinder" size="0.04 0.01" pos="-0.06 -0.05 0" euler="1.5707963 0 0" mass="0.1"/>
      <!-- Free hinge 0.03 m above the cart origin; positive angle leans the tip toward +x. -->
      <body name="pole" pos="0 0 0.03">
        <joint name="pole_hinge" type="hinge" axis="0 1 0"/>
        <geom name="pole" type="box" size="0.01 0.01 0.5" pos="0 0 0.5" mass="0.2" rgba="0.9 0.5 0.1 1"/>
        <geom name="tip" type="sphere" size="0.01" pos="0 0 1.0" mass="0.02" rgba="0.9 0.1 0.1 1"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- All four wheel motors lumped: ctrl = wheel speed (rad/s), gear = 1 / 0.04 m. -->
    <velocity name="drive" joint="cart_x" gear="25" kv="0.15" ctrlrange="-10 10" forcerange="-1 1"/>
  </actuator>
</mujoco>
