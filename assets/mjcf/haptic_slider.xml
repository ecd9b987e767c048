<!--
  The haptic device of the testbed: a one-DOF slider (the handle) pushed by the operator and pushed back by a
  remote wall whose force reaches it through MuJoCo's native actuator delay buffer.

  Every physical number below is a placeholder: testbed.device.build_model sets the mass, damping, stiffness,
  timestep, buffer capacity, delay and wall position from the experiment through mjSpec. Do not edit them here
  to change an experiment; change the experiment's TOML instead.

  Units: SI (m, kg, s, N). The handle moves along x; x = 0 is the spring's rest position, which is also where
  the wall's face sits for the linear-spring environment.
-->
<mujoco model="haptic_slider">
  <compiler autolimits="true" angle="radian"/>
  <option timestep="0.001" integrator="RK4" gravity="0 0 0"/>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <worldbody>
    <light name="key" pos="0 -0.3 0.4" dir="0 0.6 -0.8"/>
    <geom name="floor" type="plane" size="0.1 0.1 0.001" pos="0 0 -0.012" rgba="0.85 0.85 0.85 1"
          contype="0" conaffinity="0"/>

    <!-- the remote environment, drawn at the device side: its force arrives only through the delayed actuator,
         so it has no contacts -->
    <body name="wall" pos="0 0 0">
      <geom name="wall" type="box" size="0.002 0.02 0.012" pos="0.012 0 0" rgba="0.75 0.3 0.25 1"
            contype="0" conaffinity="0"/>
    </body>

    <body name="handle" pos="0 0 0">
      <joint name="slide" type="slide" axis="1 0 0" damping="100"/>
      <inertial pos="0 0 0" mass="1" diaginertia="1e-4 1e-4 1e-4"/>
      <geom name="handle" type="box" size="0.01 0.008 0.008" rgba="0.2 0.45 0.8 1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>

  <actuator>
    <!-- F_h: the operator's force on the handle, N -->
    <motor name="operator" joint="slide" gear="1"/>
    <!-- F_e: the remote wall's force, N, positive pushing the handle towards -x. Its command (written every
         physics step from the remote side's position) is read back at time - delay from the ring buffer.
         With no delay at all and the linear spring, build_model turns it into an affine bias actuator,
         force = k x, evaluated continuously inside every RK4 stage. -->
    <motor name="wall" joint="slide" gear="-1" nsample="1" delay="0" interp="cubic"/>
  </actuator>

  <sensor>
    <jointpos name="x" joint="slide"/>
    <jointvel name="v" joint="slide"/>
    <actuatorfrc name="f_operator" actuator="operator"/>
    <actuatorfrc name="f_wall" actuator="wall"/>
  </sensor>
</mujoco>
