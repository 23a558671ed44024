<!--
  uFactory xArm 6 with the xArm parallel gripper, written for navir from the
  public kinematics (URDF joint origins, DH table, limits and efforts in
  docs/reference.md section 6). No meshes: links are capsules and cylinders of the
  right lengths, masses close to the published link masses.

  Frames follow the URDF exactly (joint origins and rpy), so joint angles mean
  the same as on the real robot: at q = 0 the flange points straight down at
  (0.207, 0, 0.112) in the base frame. The flange (link6) z axis points out of
  the tool; the gripper fingers slide along the flange y axis; the `tcp` site
  sits 0.172 m past the flange, between the finger pads.

  Collision groups: robot geoms are contype 2 / conaffinity 1, so they collide
  with the world and objects (contype 1) but not with each other, which keeps
  collision detection cheap.
-->
<mujoco model="xarm6">
  <compiler angle="radian" autolimits="true" inertiafromgeom="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10">
    <!-- resting objects sleep until touched: ~3x cheaper physics in the cell -->
    <flag sleep="enable"/>
  </option>

  <default>
    <default class="xarm6">
      <geom contype="2" conaffinity="1" condim="3" friction="0.8 0.02 0.001" group="2"
            rgba="0.92 0.92 0.92 1" solref="0.01 1" solimp="0.95 0.99 0.001"/>
      <joint damping="1" armature="0.1" frictionloss="0.05"/>
      <position dampratio="1"/>
      <default class="wrist">
        <joint armature="0.05" damping="0.5"/>
      </default>
      <default class="finger">
        <joint type="slide" axis="0 1 0" range="0 0.0425" armature="0.01" damping="2" frictionloss="0"/>
        <geom rgba="0.2 0.2 0.2 1"/>
        <default class="pad">
          <!-- High friction, torsional friction (condim 4) and stiff contact
               so a 5 cm cube and a 6 cm ball stay put under a 30 cm lift. -->
          <geom type="box" size="0.012 0.004 0.02" condim="4" friction="1.5 0.02 0.001"
                solref="0.005 1" solimp="0.97 0.995 0.001" priority="1" rgba="0.1 0.1 0.1 1"/>
        </default>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link_base" childclass="xarm6">
      <geom name="base" type="cylinder" fromto="0 0 0 0 0 0.14" size="0.065" mass="2.7"/>
      <body name="link1" pos="0 0 0.267" gravcomp="1">
        <joint name="joint1" axis="0 0 1" range="-6.283185 6.283185"/>
        <geom name="link1" type="cylinder" fromto="0 0 -0.125 0 0 0.02" size="0.05" mass="2.2"/>
        <body name="link2" quat="0.7071068 -0.7071068 0 0" gravcomp="1">
          <joint name="joint2" axis="0 0 1" range="-2.059 2.0944"/>
          <geom name="shoulder" type="cylinder" fromto="0 0 -0.06 0 0 0.06" size="0.05" mass="0.6"/>
          <geom name="upper_arm" type="capsule" fromto="0 -0.02 0 0.0535 -0.2845 0" size="0.042" mass="1.4"/>
          <body name="link3" pos="0.0535 -0.2845 0" gravcomp="1">
            <joint name="joint3" axis="0 0 1" range="-3.927 0.19198"/>
            <geom name="elbow" type="cylinder" fromto="0 0 -0.055 0 0 0.055" size="0.045" mass="0.5"/>
            <geom name="elbow_link" type="capsule" fromto="0 0 0 0.0775 0.05 0" size="0.042" mass="0.3"/>
            <geom name="forearm" type="capsule" fromto="0.0775 0.05 0 0.0775 0.27 0" size="0.038" mass="0.8"/>
            <body name="link4" pos="0.0775 0.3425 0" quat="0.7071068 -0.7071068 0 0" gravcomp="1">
              <joint name="joint4" class="wrist" axis="0 0 1" range="-6.283185 6.283185"/>
              <geom name="wrist1" type="cylinder" fromto="0 -0.05 0 0 0.05 0" size="0.04" mass="0.9"/>
              <geom name="forearm_end" type="capsule" fromto="0 0 -0.07 0 0 -0.02" size="0.038" mass="0.5"/>
              <body name="link5" quat="0.7071068 0.7071068 0 0" gravcomp="1">
                <joint name="joint5" class="wrist" axis="0 0 1" range="-1.69297 3.141593"/>
                <geom name="wrist2" type="capsule" fromto="0.02 0 0 0.076 0 0" size="0.038" mass="0.7"/>
                <geom name="wrist3" type="capsule" fromto="0.076 0 0 0.076 0.06 0" size="0.035" mass="0.5"/>
                <body name="link6" pos="0.076 0.097 0" quat="0.7071068 -0.7071068 0 0" gravcomp="1">
                  <joint name="joint6" class="wrist" axis="0 0 1" range="-6.283185 6.283185"/>
                  <geom name="flange" type="cylinder" fromto="0 0 -0.012 0 0 0" size="0.032" mass="0.15"/>
                  <site name="flange" pos="0 0 0" size="0.005" rgba="1 0 0 1" group="4"/>
                  <!-- xArm gripper body -->
                  <geom name="gripper_mount" type="cylinder" fromto="0 0 0 0 0 0.03" size="0.037" mass="0.2"/>
                  <geom name="gripper_body" type="box" pos="0 0 0.075" size="0.028 0.065 0.045" mass="0.5"
                        rgba="0.85 0.85 0.85 1"/>
                  <camera name="wrist" pos="-0.065 0 0.07" xyaxes="0 1 0 0.985 0 0.174" fovy="75"/>
                  <site name="tcp" pos="0 0 0.172" size="0.006" rgba="0 1 0 1" group="4"/>
                  <body name="left_finger" gravcomp="1">
                    <joint name="left_finger" class="finger"/>
                    <geom name="left_finger" class="finger" type="box" pos="0 0.013 0.157"
                          size="0.012 0.005 0.035" mass="0.04"/>
                    <geom name="left_pad" class="pad" pos="0 0.004 0.172" mass="0.01"/>
                  </body>
                  <body name="right_finger" gravcomp="1">
                    <joint name="right_finger" class="finger" axis="0 -1 0"/>
                    <geom name="right_finger" class="finger" type="box" pos="0 -0.013 0.157"
                          size="0.012 0.005 0.035" mass="0.04"/>
                    <geom name="right_pad" class="pad" pos="0 -0.004 0.172" mass="0.01"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="left_finger" body2="right_finger"/>
  </contact>

  <tendon>
    <!-- Gripper opening (m) = sum of the two finger slides, 0 .. 0.085. -->
    <fixed name="gripper">
      <joint joint="left_finger" coef="1"/>
      <joint joint="right_finger" coef="1"/>
    </fixed>
  </tendon>

  <equality>
    <!-- The real four-bar linkage moves both fingers together. -->
    <joint name="finger_coupling" joint1="right_finger" joint2="left_finger" polycoef="0 1 0 0 0"
           solref="0.005 1"/>
  </equality>

  <actuator>
    <position name="joint1" class="xarm6" joint="joint1" kp="2000" ctrlrange="-6.283185 6.283185" forcerange="-50 50"/>
    <position name="joint2" class="xarm6" joint="joint2" kp="2000" ctrlrange="-2.059 2.0944" forcerange="-50 50"/>
    <position name="joint3" class="xarm6" joint="joint3" kp="1500" ctrlrange="-3.927 0.19198" forcerange="-32 32"/>
    <position name="joint4" class="xarm6" joint="joint4" kp="800" ctrlrange="-6.283185 6.283185" forcerange="-32 32"/>
    <position name="joint5" class="xarm6" joint="joint5" kp="800" ctrlrange="-1.69297 3.141593" forcerange="-32 32"/>
    <position name="joint6" class="xarm6" joint="joint6" kp="500" ctrlrange="-6.283185 6.283185" forcerange="-20 20"/>
    <!-- ctrl = commanded opening in metres; the force limit is the grip force. -->
    <position name="gripper" class="xarm6" tendon="gripper" kp="1500" ctrlrange="0 0.085" forcerange="-40 40"/>
  </actuator>

  <!-- Named poses, gripper open and pointing down (TCP in the base frame):
       home (0.25, 0, 0.40), ready (0.40, 0, 0.22), up (0.30, 0, 0.52). -->
  <keyframe>
    <key name="home" qpos="0 -0.7037 -1.0874 0 1.7911 0 0.0425 0.0425" ctrl="0 -0.7037 -1.0874 0 1.7911 0 0.085"/>
    <key name="ready" qpos="0 -0.2576 -0.8994 0 1.157 0 0.0425 0.0425" ctrl="0 -0.2576 -0.8994 0 1.157 0 0.085"/>
    <key name="up" qpos="0 -0.3142 -1.7668 0 2.081 0 0.0425 0.0425" ctrl="0 -0.3142 -1.7668 0 2.081 0 0.085"/>
  </keyframe>
</mujoco>
