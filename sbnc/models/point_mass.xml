<!-- A 2-D point mass driven by forces; its obstacles live in the cost (sbnc/tasks/point_mass.py). -->
<mujoco model="point_mass">
  <option timestep="0.02" integrator="implicitfast" gravity="0 0 0"/>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="2 2 0.1" rgba="0.9 0.9 0.9 1" contype="0" conaffinity="0"/>
    <body name="mass" pos="0 0 0.05">
      <joint name="x" type="slide" axis="1 0 0" damping="1"/>
      <joint name="y" type="slide" axis="0 1 0" damping="1"/>
      <geom name="ball" type="sphere" size="0.05" mass="1" rgba="0.8 0.2 0.2 1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x" gear="4" ctrlrange="-1 1" ctrllimited="true"/>
    <motor name="fy" joint="y" gear="4" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
  <keyframe>
    <key name="start" qpos="-1 0"/>
  </keyframe>
</mujoco>
