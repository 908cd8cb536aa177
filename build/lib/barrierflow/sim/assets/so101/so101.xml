<!--
  SO-101 (5-DoF arm + gripper), primitive-geometry model written for barrierflow.
  Kinematic parameters (body pos/quat, joint axes and ranges, gripperframe site, masses,
  actuator gains, damping/friction/armature) from the public SO-ARM100 description
  (TheRobotStudio/SO-ARM100, Apache-2.0) as packaged in MuJoCo Menagerie
  (google-deepmind/mujoco_menagerie, trs_so_arm100/so101, Apache-2.0), "new calibration"
  (zero = mid-range). Meshes replaced by capsules and boxes. Every joint has pos = 0
  (offsets live in body pos) so pytorch-kinematics parses the same file exactly.
  The robot alone: scenes include this file and add floor, table, lights and objects.
-->
<mujoco model="so101">
  <compiler angle="radian"/>

  <default>
    <default class="so101">
      <joint axis="0 0 1" damping="0.60" frictionloss="0.052" armature="0.028"/>
      <position kp="998.22" kv="2.731" forcerange="-2.94 2.94"/>
      <geom contype="2" conaffinity="1" rgba="0.95 0.75 0.2 1" density="0"/>
      <default class="so101_link">
        <geom type="capsule" size="0.018"/>
      </default>
      <default class="so101_jaw">
        <geom type="box" friction="1.5 0.02 0.001" condim="4" solref="0.004 1"
              rgba="0.2 0.2 0.2 1" priority="1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="so101">
      <geom name="base_geom" type="cylinder" size="0.045 0.03" pos="0 0 0.03" rgba="0.2 0.2 0.2 1"/>
      <body name="shoulder" pos="0.0388353 0 0.0624" quat="0 0 -1 0">
        <inertial pos="0 0 -0.03" mass="0.147" diaginertia="0.0001 0.0001 0.0001"/>
        <joint name="shoulder_pan" range="-1.91986 1.91986"/>
        <geom name="shoulder_geom" class="so101_link" fromto="0 0 0 -0.0303992 -0.0182778 -0.0542"/>
        <body name="upper_arm" pos="-0.0303992 -0.0182778 -0.0542" quat="0.5 -0.5 -0.5 -0.5">
          <inertial pos="-0.056 -0.014 0" mass="0.100" diaginertia="0.0001 0.0001 0.0001"/>
          <joint name="shoulder_lift" range="-1.74533 1.74533"/>
          <geom name="upper_arm_geom" class="so101_link" fromto="0 0 0 -0.11257 -0.028 0"/>
          <body name="lower_arm" pos="-0.11257 -0.028 0" quat="0.707107 0 0 0.707107">
            <inertial pos="-0.067 0.0026 0" mass="0.103" diaginertia="0.0001 0.0001 0.0001"/>
            <joint name="elbow_flex" range="-1.69 1.69"/>
            <geom name="lower_arm_geom" class="so101_link" size="0.015" fromto="0 0 0 -0.1349 0.0052 0"/>
            <body name="wrist" pos="-0.1349 0.0052 0" quat="0.707107 0 0 -0.707107">
              <inertial pos="0 -0.03 0.009" mass="0.104" diaginertia="0.00005 0.00005 0.00005"/>
              <joint name="wrist_flex" range="-1.65806 1.65806"/>
              <geom name="wrist_geom" class="so101_link" size="0.015" fromto="0 0 0 0 -0.0611 0.0181"/>
              <body name="gripper" pos="0 -0.0611 0.0181" quat="0.0172091 -0.0172091 0.706897 0.706897">
                <inertial pos="0 0 -0.04" mass="0.087" diaginertia="0.00003 0.00003 0.00003"/>
                <joint name="wrist_roll" range="-2.74385 2.84121"/>
                <geom name="gripper_body_geom" type="box" size="0.022 0.018 0.02" pos="0 0 -0.03"/>
                <geom name="fixed_jaw" class="so101_jaw" size="0.004 0.012 0.0225" pos="-0.0239 0 -0.0825"/>
                <site name="gripperframe" pos="-0.0079 -0.000218121 -0.0981274"
                      quat="0.707107 0 0.707107 0" size="0.004" rgba="1 0 0 1" group="3"/>
                <camera name="wrist" pos="0.035 0 -0.015" xyaxes="0 -1 0 1 0 0.35" fovy="75"/>
                <body name="moving_jaw" pos="0.0202 0.0188 -0.0234" quat="0.707107 0.707107 0 0">
                  <inertial pos="-0.02 -0.04 0.019" mass="0.012" diaginertia="0.000005 0.000005 0.000005"/>
                  <joint name="gripper" range="-0.174533 1.74533"/>
                  <geom name="moving_jaw_geom" class="so101_jaw" size="0.004 0.0225 0.012" pos="-0.0265 -0.059 0.0188"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position class="so101" name="shoulder_pan" joint="shoulder_pan" ctrlrange="-1.91986 1.91986"/>
    <position class="so101" name="shoulder_lift" joint="shoulder_lift" ctrlrange="-1.74533 1.74533"/>
    <position class="so101" name="elbow_flex" joint="elbow_flex" ctrlrange="-1.69 1.69"/>
    <position class="so101" name="wrist_flex" joint="wrist_flex" ctrlrange="-1.65806 1.65806"/>
    <position class="so101" name="wrist_roll" joint="wrist_roll" ctrlrange="-2.74385 2.84121"/>
    <position class="so101" name="gripper" joint="gripper" ctrlrange="-0.174533 1.74533"/>
  </actuator>
</mujoco>
