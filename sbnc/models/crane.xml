<!--
  Luffing crane carrying a payload on a hoisted cable (the sbnc "crane" task).

  Written for sbnc from the published task numbers (shared/facts/tasks.md, "Crane").
  Frames: the boom points along +y at zero slew; positive luff raises its tip.
  State: nq = 9 (slew, luff, payload free joint), nv = 8; controls: slew, luff, hoist.
-->
<mujoco model="crane">
  <compiler angle="radian" autolimits="true"/>

  <!-- Stages the model never uses, off for both engines: nothing collides (below), and there
       are no equality constraints or frictionloss. The physics is unchanged (identical C
       rollouts); MJX prunes these stages from the model's sizes already. Springs stay on
       although every stiffness is 0: skipping them reorders MJX's float32 sums, which the
       cable's chaotic swing grows into cost differences far above rounding. -->
  <option timestep="0.01" integrator="implicitfast" iterations="1" ls_iterations="5">
    <flag contact="disable" equality="disable" frictionloss="disable"/>
  </option>

  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>

  <default>
    <joint damping="1e-4"/>
    <!-- Nothing collides; the floor is only drawn. Floor contacts of the thin, light capsule
         blew up its spin under the one-iteration solver, and a contact-free model spares
         every MJX rollout its collision pass. -->
    <geom contype="0" conaffinity="0"/>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.75 0.75 0.75" rgb2="0.65 0.65 0.65"
             width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
  </asset>

  <worldbody>
    <light pos="0 1 4" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="5 5 0.1" material="grid"/>

    <body name="base" pos="0 0 0.3">
      <geom name="base" type="box" size="0.2 0.2 0.05" rgba="0.3 0.3 0.3 1"/>

      <body name="trunk" pos="0 0 0.05">
        <joint name="slew" type="hinge" axis="0 0 1"/>
        <geom name="trunk" type="cylinder" size="0.05 0.075" pos="0 0 0.075"
              rgba="0.95 0.7 0.1 1"/>

        <body name="boom" pos="0 0 0.15">
          <joint name="luff" type="hinge" axis="1 0 0" range="0 1.0471976"/>
          <geom name="boom" type="box" size="0.0375 1.22 0.0375" pos="0 1.22 0" density="100"
                rgba="0.95 0.55 0.1 1"/>
          <site name="boom_tip" pos="0 2.44 0" size="0.02" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
    </body>

    <!-- The capsule's axis is the body z axis; its centre is the body origin. At qpos0 it hangs
         straight below the (horizontal) boom's tip, so that the hoist's dampratio, which the
         compiler resolves at qpos0, sees a hanging cable; the keyframe holds the nominal start. -->
    <body name="payload" pos="0 2.44 0.3">
      <!-- A free joint declared as a joint, so that the default damping applies to it. -->
      <joint name="payload" type="free"/>
      <geom name="payload" type="capsule" size="0.01 0.15" rgba="0.55 0.55 0.55 1"/>
      <site name="payload_top" pos="0 0 0.15" size="0.012" rgba="0.2 0.2 0.2 1"/>
      <site name="payload_end" pos="0 0 -0.15" size="0.012" rgba="0.8 0.2 0.2 1"/>
    </body>

    <body name="target" mocap="true" pos="0.05 2.0 0.3">
      <site name="target" type="sphere" size="0.03" rgba="0.1 0.8 0.2 0.8"/>
    </body>
  </worldbody>

  <tendon>
    <spatial name="cable" width="0.004" rgba="0.15 0.15 0.15 1">
      <site site="boom_tip"/>
      <site site="payload_top"/>
    </spatial>
  </tendon>

  <actuator>
    <position name="slew" joint="slew" kp="10" dampratio="1" ctrlrange="-1 1"/>
    <position name="luff" joint="luff" kp="100" dampratio="1" ctrlrange="0 1"/>
    <!-- A cable can only pull: the hoist force is clipped to [-10, 0] N. -->
    <position name="hoist" tendon="cable" kp="10" dampratio="1" ctrlrange="0.05 2.0"
              forcerange="-10 0"/>
  </actuator>

  <!-- Nominal start: payload centre at (0, 2.32, 0.3) hanging at rest below the boom tip.
       ctrl holds this pose: luff ctrl = luff angle + gravity sag (torque / kp), hoist ctrl =
       cable length - payload weight / kp (the servo stretches under load). -->
  <keyframe>
    <key name="home" qpos="0 0.3149248 0 2.32 0.3 1 0 0 0" ctrl="0 0.4935132 0.7092112"/>
  </keyframe>

  <sensor>
    <framepos name="payload_pos" objtype="site" objname="payload_end"
              reftype="site" refname="target"/>
    <framelinvel name="payload_vel" objtype="site" objname="payload_end"
                 reftype="site" refname="target"/>
  </sensor>
</mujoco>
