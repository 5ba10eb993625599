<!-- Shared scene for every unisteer task: table, lights, side camera and the floating
     parallel-jaw gripper. The gripper body "hand" has a free joint and is pulled toward the
     mocap body "hand_target" by a soft weld; the environment moves the mocap with velocity
     limits, so the hand never teleports and every contact is physical.
     Frames: world z = 0 is the nominal table top; hand frame origin = tool centre point (TCP)
     between the finger pads; fingers point along the hand's -z and close along its x axis.
     Collision bits: 1 = rigid bodies (table, gripper, objects); 2 = cloth (flex). -->
<mujoco>
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.00166667" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="0"/>
  </visual>
  <default>
    <geom solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <default class="finger">
      <geom type="box" friction="1.0 0.01 0.001" condim="4" rgba="0.25 0.25 0.28 1"/>
    </default>
    <default class="object">
      <geom priority="1" condim="4" friction="1.0 0.01 0.001" contype="1" conaffinity="1"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.45 0.35" rgb2="0.5 0.4 0.3"
             width="64" height="64"/>
    <material name="table" texture="grid" texrepeat="6 6"/>
  </asset>
  <worldbody>
    <light name="key" pos="0.3 -0.4 1.2" dir="-0.3 0.4 -1" diffuse="0.8 0.8 0.8" castshadow="false"/>
    <light name="fill" pos="-0.4 0.3 1.0" dir="0.4 -0.3 -1" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <geom name="floor" type="plane" size="2 2 0.1" pos="0 0 -0.6" rgba="0.2 0.22 0.25 1"
          contype="0" conaffinity="0"/>
    <body name="table" pos="0 0 -0.02">
      <geom name="table_top" type="box" size="0.4 0.4 0.02" material="table"
            contype="1" conaffinity="1" friction="0.8 0.01 0.001"/>
      <geom name="table_cloth" type="plane" size="0.4 0.4 0.01" pos="0 0 0.02" rgba="0 0 0 0" contype="2" conaffinity="2" group="4"/>
    </body>
    <camera name="side" pos="0.0 -0.5 0.4" xyaxes="1 0 0 0 0.4 0.5" fovy="45"/>
    <body name="hand_target" mocap="true" pos="0 0 0.25">
      <geom type="sphere" size="0.004" rgba="0 1 0 0.3" contype="0" conaffinity="0" group="4"/>
    </body>
    <body name="hand" pos="0 0 0.25" gravcomp="1">
      <freejoint name="hand_free"/>
      <geom name="palm" type="box" size="0.05 0.015 0.012" pos="0 0 0.075" mass="0.3"
            rgba="0.35 0.35 0.4 1"/>
      <geom name="wrist" type="cylinder" size="0.015 0.03" pos="0 0 0.115" mass="0.05"
            rgba="0.35 0.35 0.4 1" contype="0" conaffinity="0"/>
      <site name="tcp" pos="0 0 0" size="0.003" rgba="1 0 0 1" group="4"/>
      <camera name="wrist" pos="0 -0.06 0.07" xyaxes="1 0 0 0 0.07 0.06" fovy="70"/>
      <body name="finger_left" gravcomp="1">
        <joint name="finger_left" type="slide" axis="1 0 0" range="0 0.045" damping="10" armature="0.001"/>
        <geom name="finger_left" class="finger" size="0.005 0.012 0.032" pos="0.005 0 0.022" mass="0.03"/>
      </body>
      <body name="finger_right" gravcomp="1">
        <joint name="finger_right" type="slide" axis="-1 0 0" range="0 0.045" damping="10" armature="0.001"/>
        <geom name="finger_right" class="finger" size="0.005 0.012 0.032" pos="-0.005 0 0.022" mass="0.03"/>
      </body>
    </body>
  </worldbody>
  <contact>
    <exclude body1="finger_left" body2="finger_right"/>
  </contact>
  <equality>
    <weld name="hand_weld" body1="hand_target" body2="hand" relpose="0 0 0 1 0 0 0" solref="0.01 1"/>
    <joint name="finger_couple" joint1="finger_right" joint2="finger_left" polycoef="0 1 0 0 0"/>
  </equality>
  <actuator>
    <position name="gripper" joint="finger_left" kp="600" ctrlrange="-0.02 0.045" forcerange="-15 15"/>
  </actuator>
</mujoco>
