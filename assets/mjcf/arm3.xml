<!--
  A three-axis device of one's own, the example of `[device] model = "arm3.xml"` (docs/devices.md, "A device of
  your own"): a three-link arm, written by hand. Any MJCF file with these names runs in the three-axis loop:

  - a site `tip`: the point the operator holds, where the loop applies every force (its own site transmissions);
  - three hinge or slide joints `j1`, `j2`, `j3` and no other degree of freedom: the device's coordinates, in
    that order (`[device] pose` gives their start values); no equality constraint (an open chain).

  The loop compensates the weight of every body (gravcomp), integrates with RK4 at its own timestep, and adds the
  plant's b as a tip damper; everything else (masses, inertias, the joints' ranges, damping, armature) is the
  file's own. Names the loop adds, not to be used here: the site `frame`, the actuators `operator_x/y/z`,
  `damper_x/y/z`, `remote_x/y/z`, `remote_n`, the sensors `loop_*`.

  This arm: j1 turns it about the vertical axis through the shoulder, j2 lifts the upper link (0.2 m, toward the
  operator at j2 = 0), j3 bends the lower link (0.18 m) against the upper one. Its masses are near points (small
  spheres) so that its inertia has a short closed form (tests/test_user_device.py):
  M11 = Izz + m2 r2^2 + m3 r3^2 + I2 + I3 (r2 = l2 cos j2, r3 = l2 cos j2 + l3 cos(j2 + j3)),
  M22 = m2 l2^2 + m3 (l2^2 + l3^2 + 2 l2 l3 cos j3) + I2 + I3, M23 = m3 (l3^2 + l2 l3 cos j3) + I3,
  M33 = m3 l3^2 + I3, M12 = M13 = 0.

  Units: SI (m, kg, kg m^2, rad). World frame (CHAI3D's): x toward the operator, y to the operator's right, z up.
-->
<mujoco model="arm3">
  <compiler autolimits="true" angle="radian" inertiafromgeom="false"/>
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81"/>

  <default>
    <geom contype="0" conaffinity="0" rgba="0.55 0.55 0.6 1"/>
    <joint axis="0 -1 0"/>
  </default>

  <worldbody>
    <light name="key" pos="0.2 -0.4 0.6" dir="-0.3 0.6 -0.8"/>
    <body name="base" pos="-0.2 0 0.1">
      <joint name="j1" axis="0 0 1" range="-1.5 1.5"/>
      <inertial pos="0 0 0" mass="0.3" diaginertia="2e-4 2e-4 3e-4"/>
      <geom name="base" type="cylinder" size="0.03 0.01" pos="0 0 -0.03"/>
      <body name="upper" pos="0 0 0">
        <joint name="j2" range="-1 1.5"/>
        <inertial pos="0.2 0 0" mass="0.2" diaginertia="2e-6 2e-6 2e-6"/>
        <geom name="upper" type="capsule" fromto="0 0 0 0.2 0 0" size="0.005"/>
        <body name="lower" pos="0.2 0 0">
          <joint name="j3" range="-2.5 0"/>
          <inertial pos="0.18 0 0" mass="0.15" diaginertia="1.5e-6 1.5e-6 1.5e-6"/>
          <geom name="lower" type="capsule" fromto="0 0 0 0.18 0 0" size="0.004"/>
          <site name="tip" pos="0.18 0 0" size="0.006" rgba="0.8 0.3 0.25 1"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
