<!--
  The Cartesian three-axis device written by hand as a device file of one's own (docs/devices.md, "A device of
  your own"): a 1 kg handle on three slide joints j1, j2, j3 along x, y, z, no damping of its own (the loop adds
  the plant's b as a tip damper), no gravity. In the loop it is the shipped cartesian3 with the plant m = 1 kg:
  tests/test_user_device.py runs both and compares their traces.
-->
<mujoco model="cartesian3_user">
  <compiler autolimits="true" angle="radian"/>
  <option timestep="0.001" integrator="RK4" gravity="0 0 0"/>
  <worldbody>
    <body name="handle">
      <joint name="j1" type="slide" axis="1 0 0"/>
      <joint name="j2" type="slide" axis="0 1 0"/>
      <joint name="j3" type="slide" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="1" diaginertia="1e-4 1e-4 1e-4"/>
      <site name="tip" pos="0 0 0"/>
    </body>
  </worldbody>
</mujoco>
