<!--
  CubeRotation: a 16-DoF LEAP-style right hand, palm up, with a free cube seated on its fingers.

  Written for sbnc from the LEAP hand's published kinematic chain (body frames, joint axes, masses
  and joint ranges: shared/facts/leap-hand-kinematics.md and tasks.md). Link shapes are primitives
  sized to the extents of the published collision boxes (MuJoCo Menagerie leap_hand); meshes are not
  available, and primitives keep MJX's collision pipeline cheap.

  Joints: each hinge turns about its body's local -z axis at the body origin. The published ranges
  of the curl joints (mcp, pip, dip, cmc, axl, thumb mcp) are the hardware ranges shifted by -0.8 rad,
  so those joints carry ref=-0.8: at qpos = -0.8 the body frames are as tabulated (finger straight).

  Contacts: only the cube is in collision layer 1 (contype 1). Hand geoms have contype 0 and
  conaffinity 1, so they touch the cube but never each other, and no hand-hand pair is ever
  tested. Each link's contact shape is a row of three spheres spanning the capsule it stands
  for (both end caps and the midpoint; knuckle block, middle link, distal link with its pad; the
  thumb has two links); one box for the palm catches a dropped cube. Geoms of class "visual"
  (group 2) carry the link masses and take part in no contact.

  Why spheres, not capsules: MJX's capsule-box test drops a contact that MuJoCo's C engine finds
  when the capsule's axis lies just outside the cube's face next to an edge (a finger pad along
  the cube's bottom edge, where the cube sits), so the two engines' rollouts parted after a few
  steps. Sphere-box contacts agree between them, and against a cube face the end spheres touch
  where the capsule's end caps did.

  The home keyframe seats the cube (centre near 0.107 0 0.087) on the distal links of the index,
  middle and ring fingers, curled back over the palm; the soft servos (kp 0.2) hold it only while
  they keep pushing, as on the published model, which drops the cube with zero control.
-->
<mujoco model="sbnc_cube_rotation">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.01" integrator="implicitfast" impratio="0.1" iterations="4" ls_iterations="10">
    <flag eulerdamp="disable"/>
  </option>

  <visual>
    <global azimuth="180" elevation="-30"/>
  </visual>
  <statistic center="0.09 -0.02 0.05" extent="0.3"/>

  <default>
    <joint damping="0.05" armature="0.001"/>
    <position kp="0.2" kv="0.01" forcerange="-1 1"/>
    <geom contype="0" conaffinity="0" friction="0.5 0.02 0.0002"/>
    <site group="4"/>

    <!-- Link bodies: mass carriers, no contact. -->
    <default class="visual">
      <geom type="box" group="2" rgba="0.2 0.2 0.2 1"/>
    </default>
    <!-- Contact shapes on the hand: massless, touch only the cube. -->
    <default class="collision">
      <geom type="sphere" conaffinity="1" density="0" group="3" rgba="0.6 0.6 0.65 0.5"/>
      <default class="pad">
        <geom friction="0.8 0.02 0.0002" rgba="0.9 0.9 0.9 1"/>
      </default>
    </default>

    <!-- Joint classes: range, zero offset and the matching servo range. -->
    <default class="mcp">
      <joint axis="0 0 -1" range="-1.114 1.43" ref="-0.8"/>
      <position ctrlrange="-1.114 1.43"/>
    </default>
    <default class="rot">
      <joint axis="0 0 -1" range="-1.047 1.047"/>
      <position ctrlrange="-1.047 1.047"/>
    </default>
    <default class="pip">
      <joint axis="0 0 -1" range="-1.306 1.085" ref="-0.8"/>
      <position ctrlrange="-1.306 1.085"/>
    </default>
    <default class="dip">
      <joint axis="0 0 -1" range="-1.166 1.242" ref="-0.8"/>
      <position ctrlrange="-1.166 1.242"/>
    </default>
    <default class="th_cmc">
      <joint axis="0 0 -1" range="-1.149 1.294" ref="-0.8"/>
      <position ctrlrange="-1.149 1.294"/>
    </default>
    <default class="th_axl">
      <joint axis="0 0 -1" range="-1.149 1.294" ref="-0.8"/>
      <position ctrlrange="-1.149 1.294"/>
    </default>
    <default class="th_mcp">
      <joint axis="0 0 -1" range="-1.27 1.643" ref="-0.8"/>
      <position ctrlrange="-1.27 1.643"/>
    </default>
    <default class="th_ipl">
      <joint axis="0 0 -1" range="-1.34 1.88"/>
      <position ctrlrange="-1.34 1.88"/>
    </default>
  </default>

  <worldbody>
    <light pos="0.1 0 0.6" dir="0 0 -1"/>

    <body name="mount">
      <geom class="visual" size="0.01 0.03 0.005" pos="0.04 0.02 0.005" mass="0.003"/>
      <!-- The position reference sits at the seated cube's centre (the published 0.03 m lies
           5.7 cm below the seat on this model, and planners lowered the cube towards it). -->
      <site name="grasp" pos="0.11 0 0.087" size="0.005"/>

      <body name="palm" pos="0.124 -0.0305 -0.0604" quat="0 0.985 0 -0.1724">
        <geom class="visual" size="0.05 0.068 0.02" pos="-0.05 -0.037 -0.012" mass="0.237"/>
        <!-- The palm only catches a dropped cube; box-box is the costliest pair in MJX, so one box. -->
        <geom name="palm" class="collision" type="box" size="0.05 0.068 0.02" pos="-0.05 -0.037 -0.012"/>

        <!-- Index finger. -->
        <body name="if_bs" pos="-0.007 0.023 -0.0187" quat="0.5 0.5 0.5 -0.5">
          <joint name="if_mcp" class="mcp"/>
          <geom class="visual" size="0.012 0.022 0.012" pos="-0.014 0.024 0.0147" mass="0.044"/>
          <body name="if_px" pos="-0.0122 0.0381 0.0145" quat="0.5 -0.5 -0.5 0.5">
            <joint name="if_rot" class="rot"/>
            <geom class="visual" size="0.015 0.012 0.01" pos="0.0075 0 -0.011" mass="0.032"/>
            <geom name="if_px0" class="collision" size="0.012" pos="-0.008 0 -0.011"/>
            <geom name="if_px1" class="collision" size="0.012" pos="0.0055 0 -0.011"/>
            <geom name="if_px2" class="collision" size="0.012" pos="0.019 0 -0.011"/>
            <body name="if_md" pos="0.015 0.0143 -0.013" quat="0.5 0.5 -0.5 0.5">
              <joint name="if_pip" class="pip"/>
              <geom class="visual" size="0.011 0.02 0.012" pos="0.003 -0.022 0.015" mass="0.037"/>
              <geom name="if_md0" class="collision" size="0.011" pos="0 -0.006 0.015"/>
              <geom name="if_md1" class="collision" size="0.011" pos="0 -0.02 0.015"/>
              <geom name="if_md2" class="collision" size="0.011" pos="0 -0.034 0.015"/>
              <body name="if_ds" pos="0 -0.0361 0.0002">
                <joint name="if_dip" class="dip"/>
                <geom class="visual" size="0.01 0.014 0.011" pos="0 -0.016 0.015" mass="0.016"/>
                <geom name="if_tip0" class="pad" size="0.011" pos="0 -0.006 0.015"/>
                <geom name="if_tip1" class="pad" size="0.011" pos="0 -0.0225 0.015"/>
                <geom name="if_tip2" class="pad" size="0.011" pos="0 -0.039 0.015"/>
                <site name="if_tip" pos="0 -0.05 0.015" size="0.003"/>
              </body>
            </body>
          </body>
        </body>

        <!-- Middle finger. -->
        <body name="mf_bs" pos="-0.0071 -0.0224 -0.0187" quat="0.5 0.5 0.5 -0.5">
          <joint name="mf_mcp" class="mcp"/>
          <geom class="visual" size="0.012 0.022 0.012" pos="-0.014 0.024 0.0147" mass="0.044"/>
          <body name="mf_px" pos="-0.0122 0.0381 0.0145" quat="0.5 -0.5 -0.5 0.5">
            <joint name="mf_rot" class="rot"/>
            <geom class="visual" size="0.015 0.012 0.01" pos="0.0075 0 -0.011" mass="0.032"/>
            <geom name="mf_px0" class="collision" size="0.012" pos="-0.008 0 -0.011"/>
            <geom name="mf_px1" class="collision" size="0.012" pos="0.0055 0 -0.011"/>
            <geom name="mf_px2" class="collision" size="0.012" pos="0.019 0 -0.011"/>
            <body name="mf_md" pos="0.015 0.0143 -0.013" quat="0.5 0.5 -0.5 0.5">
              <joint name="mf_pip" class="pip"/>
              <geom class="visual" size="0.011 0.02 0.012" pos="0.003 -0.022 0.015" mass="0.037"/>
              <geom name="mf_md0" class="collision" size="0.011" pos="0 -0.006 0.015"/>
              <geom name="mf_md1" class="collision" size="0.011" pos="0 -0.02 0.015"/>
              <geom name="mf_md2" class="collision" size="0.011" pos="0 -0.034 0.015"/>
              <body name="mf_ds" pos="0 -0.0361 0.0002">
                <joint name="mf_dip" class="dip"/>
                <geom class="visual" size="0.01 0.014 0.011" pos="0 -0.016 0.015" mass="0.016"/>
                <geom name="mf_tip0" class="pad" size="0.011" pos="0 -0.006 0.015"/>
                <geom name="mf_tip1" class="pad" size="0.011" pos="0 -0.0225 0.015"/>
                <geom name="mf_tip2" class="pad" size="0.011" pos="0 -0.039 0.015"/>
                <site name="mf_tip" pos="0 -0.05 0.015" size="0.003"/>
              </body>
            </body>
          </body>
        </body>

        <!-- Ring finger. -->
        <body name="rf_bs" pos="-0.0071 -0.0678 -0.0187" quat="0.5 0.5 0.5 -0.5">
          <joint name="rf_mcp" class="mcp"/>
          <geom class="visual" size="0.012 0.022 0.012" pos="-0.014 0.024 0.0147" mass="0.044"/>
          <body name="rf_px" pos="-0.0122 0.0381 0.0145" quat="0.5 -0.5 -0.5 0.5">
            <joint name="rf_rot" class="rot"/>
            <geom class="visual" size="0.015 0.012 0.01" pos="0.0075 0 -0.011" mass="0.032"/>
            <geom name="rf_px0" class="collision" size="0.012" pos="-0.008 0 -0.011"/>
            <geom name="rf_px1" class="collision" size="0.012" pos="0.0055 0 -0.011"/>
            <geom name="rf_px2" class="collision" size="0.012" pos="0.019 0 -0.011"/>
            <body name="rf_md" pos="0.015 0.0143 -0.013" quat="0.5 0.5 -0.5 0.5">
              <joint name="rf_pip" class="pip"/>
              <geom class="visual" size="0.011 0.02 0.012" pos="0.003 -0.022 0.015" mass="0.037"/>
              <geom name="rf_md0" class="collision" size="0.011" pos="0 -0.006 0.015"/>
              <geom name="rf_md1" class="collision" size="0.011" pos="0 -0.02 0.015"/>
              <geom name="rf_md2" class="collision" size="0.011" pos="0 -0.034 0.015"/>
              <body name="rf_ds" pos="0 -0.0361 0.0002">
                <joint name="rf_dip" class="dip"/>
                <geom class="visual" size="0.01 0.014 0.011" pos="0 -0.016 0.015" mass="0.016"/>
                <geom name="rf_tip0" class="pad" size="0.011" pos="0 -0.006 0.015"/>
                <geom name="rf_tip1" class="pad" size="0.011" pos="0 -0.0225 0.015"/>
                <geom name="rf_tip2" class="pad" size="0.011" pos="0 -0.039 0.015"/>
                <site name="rf_tip" pos="0 -0.05 0.015" size="0.003"/>
              </body>
            </body>
          </body>
        </body>

        <!-- Thumb. -->
        <body name="th_mp" pos="-0.0693 -0.0012 -0.0216" quat="0.7071 0 0.7071 0">
          <joint name="th_cmc" class="th_cmc"/>
          <geom class="visual" size="0.015 0.012 0.01" pos="-0.0075 0 -0.011" mass="0.032"/>
          <body name="th_bs" pos="0 0.0143 -0.013" quat="0.5 0.5 -0.5 0.5">
            <joint name="th_axl" class="th_axl"/>
            <geom class="visual" size="0.009 0.015 0.006" pos="0 0 -0.008" mass="0.003"/>
            <body name="th_px" pos="0 0.0145 -0.017" quat="0.7071 -0.7071 0 0">
              <joint name="th_mcp" class="th_mcp"/>
              <geom class="visual" size="0.01 0.02 0.012" pos="0 0.015 -0.014" mass="0.038"/>
              <geom name="th_px0" class="collision" size="0.011" pos="0 0.006 -0.014"/>
              <geom name="th_px1" class="collision" size="0.011" pos="0 0.021 -0.014"/>
              <geom name="th_px2" class="collision" size="0.011" pos="0 0.036 -0.014"/>
              <body name="th_ds" pos="0 0.0466 0.0002" quat="0 0 0 1">
                <joint name="th_ipl" class="th_ipl"/>
                <geom class="visual" size="0.01 0.02 0.012" pos="0 -0.015 -0.015" mass="0.049"/>
                <geom name="th_tip0" class="pad" size="0.011" pos="0 -0.006 -0.015"/>
                <geom name="th_tip1" class="pad" size="0.011" pos="0 -0.0275 -0.015"/>
                <geom name="th_tip2" class="pad" size="0.011" pos="0 -0.049 -0.015"/>
                <site name="th_tip" pos="0 -0.06 -0.015" size="0.003"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <body name="cube" pos="0.11 0 0.1">
      <freejoint name="cube"/>
      <geom name="cube" type="box" size="0.035 0.035 0.035" mass="0.108" contype="1"
        friction="0.5 0.02 0.0002" rgba="0.85 0.45 0.1 1"/>
      <!-- Face markers make the cube's orientation visible; they take part in no contact. -->
      <geom type="box" size="0.02 0.02 0.001" pos="0 0 0.035" rgba="0.1 0.4 0.9 1" mass="0"/>
      <geom type="box" size="0.02 0.001 0.02" pos="0 0.035 0" rgba="0.1 0.8 0.2 1" mass="0"/>
      <geom type="box" size="0.001 0.02 0.02" pos="0.035 0 0" rgba="0.9 0.1 0.1 1" mass="0"/>
    </body>
  </worldbody>

  <actuator>
    <position name="if_mcp" joint="if_mcp" class="mcp"/>
    <position name="if_rot" joint="if_rot" class="rot"/>
    <position name="if_pip" joint="if_pip" class="pip"/>
    <position name="if_dip" joint="if_dip" class="dip"/>
    <position name="mf_mcp" joint="mf_mcp" class="mcp"/>
    <position name="mf_rot" joint="mf_rot" class="rot"/>
    <position name="mf_pip" joint="mf_pip" class="pip"/>
    <position name="mf_dip" joint="mf_dip" class="dip"/>
    <position name="rf_mcp" joint="rf_mcp" class="mcp"/>
    <position name="rf_rot" joint="rf_rot" class="rot"/>
    <position name="rf_pip" joint="rf_pip" class="pip"/>
    <position name="rf_dip" joint="rf_dip" class="dip"/>
    <position name="th_cmc" joint="th_cmc" class="th_cmc"/>
    <position name="th_axl" joint="th_axl" class="th_axl"/>
    <position name="th_mcp" joint="th_mcp" class="th_mcp"/>
    <position name="th_ipl" joint="th_ipl" class="th_ipl"/>
  </actuator>

  <!-- The cube seated on the curled index, middle and ring distal links, found by holding this pose
    with stiff servos until the cube came to rest; ctrl is the pose plus the gravity and contact load
    divided by kp, so the nominal (soft) servos start in equilibrium. -->
  <keyframe>
    <key name="home"
      qpos="0.7994 0.1002 0.0007 0.3002  0.7997 0.0000 0.0013 0.3005  1.0001 -0.6008 -0.2994 0.3003  -0.0012 -0.0009 0.0006 0.0001
            0.1074 0.0002 0.0874  1.0000 -0.0012 0.0027 0.0001"
      ctrl="0.8565 0.0834 -0.0718 0.2753  0.8342 -0.0046 -0.1258 0.2552  0.9887 -0.5200 -0.3580 0.2654  0.1160 0.0877 -0.0560 -0.0115"/>
  </keyframe>
</mujoco>
