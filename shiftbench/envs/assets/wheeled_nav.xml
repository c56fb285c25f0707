<!-- ShiftBench WheeledNav: a differential-drive robot (two driven rear wheels, one front caster ball) on a floor.
     Forward is the chassis' +x axis; world units are metres. See shiftbench.envs.wheeled_nav for the numbers. -->
<mujoco model="wheeled_nav">
  <compiler angle="degree"/>
  <option timestep="0.01" integrator="implicitfast"/>
  <visual>
    <global offwidth="256" offheight="256"/>
    <headlight diffuse="0.3 0.3 0.3" ambient="0.2 0.2 0.2"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.7 0.75 0.7" rgb2="0.55 0.6 0.55" width="300" height="300"/>
    <material name="grid" texture="grid" texrepeat="10 10" reflectance="0"/>
  </asset>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true" diffuse="0.5 0.5 0.5"/>
    <geom name="floor" type="plane" size="5 5 0.1" material="grid"/>
    <!-- the (unobserved) target, drawn only: a site has no collision; WheeledNavEnv moves it each reset -->
    <site name="target" type="cylinder" size="0.2 0.002" pos="0 0 0.002" rgba="0.1 0.7 0.1 0.6"/>
    <camera name="top" pos="0 0 2.2" xyaxes="1 0 0 0 1 0"/>
    <body name="chassis" pos="0 0 0.05">
      <freejoint name="root"/>
      <geom name="chassis" type="box" size="0.1 0.07 0.025" pos="0.03 0 0.01" mass="1.0" rgba="0.2 0.3 0.8 1"/>
      <geom name="nose" type="box" size="0.015 0.03 0.01" pos="0.13 0 0.03" mass="0.01" rgba="0.9 0.2 0.2 1"/>
      <body name="left_wheel" pos="0 0.09 0">
        <joint name="left" type="hinge" axis="0 1 0" damping="0.001"/>
        <geom type="cylinder" size="0.05 0.012" euler="90 0 0" mass="0.1" friction="1.5 0.01 0.001" rgba="0.1 0.1 0.1 1"/>
      </body>
      <body name="right_wheel" pos="0 -0.09 0">
        <joint name="right" type="hinge" axis="0 1 0" damping="0.001"/>
        <geom type="cylinder" size="0.05 0.012" euler="90 0 0" mass="0.1" friction="1.5 0.01 0.001" rgba="0.1 0.1 0.1 1"/>
      </body>
      <geom name="caster" type="sphere" size="0.02" pos="0.1 0 -0.03" mass="0.01" condim="1" priority="1" friction="0 0 0" rgba="0.5 0.5 0.5 1"/>
    </body>
  </worldbody>
  <actuator>
    <!-- ctrl in [-1, 1] is the wheel speed target as a fraction of 20 rad/s (1 m/s at the rim) -->
    <velocity name="left" joint="left" gear="0.05" kv="4" ctrlrange="-1 1" ctrllimited="true"/>
    <velocity name="right" joint="right" gear="0.05" kv="4" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
