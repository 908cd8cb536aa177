<!--
  Quanser QArm (4-DoF arm + two-finger gripper), primitive-geometry model written for
  barrierflow from Quanser's published standard DH parameters (QArm user manual and the
  Quanser QArm URDF, BSD-3-Clause): L1 = 0.14, L2 = 0.35, L3 = 0.05, L4 = 0.25, L5 = 0.15,
  beta = atan(L3/L2), Lambda2 = sqrt(L2^2 + L3^2), Lambda3 = L4 + L5, rows
  (0, -pi/2, L1, phi1), (Lambda2, 0, 0, phi2 + beta - pi/2), (0, -pi/2, 0, phi3 - beta),
  (0, 0, Lambda3, phi4). We use DH's shoulder height 0.14 (the URDF has 0.1397714).
  Each DH row i becomes body i+1 with pos (a_i, 0, d_i) and quat Rx(alpha_i) Rz(offset_{i+1});
  every joint is a hinge about local z at pos = 0 (pytorch-kinematics parses it exactly).
  Home phi = 0 puts the tool site at (0.45, 0, 0.49). Limits: base +-170 deg, shoulder
  +-85 deg, elbow -95..+75 deg, wrist +-160 deg. The wrist rolls about the forearm axis.
  Masses and gains are plausible values, not Quanser's (not published); arm bodies use
  gravity compensation like the real arm's position controller.
-->
<mujoco model="qarm">
  <compiler angle="radian"/>
  <default>
    <default class="qarm">
      <joint axis="0 0 1" damping="2.0" armature="0.05" frictionloss="0.05"/>
      <position kp="300" kv="15" forcerange="-40 40"/>
      <geom contype="2" conaffinity="1" rgba="0.15 0.15 0.18 1" density="0"/>
      <default class="qarm_link">
        <geom type="capsule" size="0.03" rgba="0.85 0.85 0.88 1"/>
      </default>
      <default class="qarm_finger">
        <joint type="slide" axis="-1 0 0" range="0 0.035" damping="5" armature="0.01" frictionloss="0"/>
        <geom type="box" size="0.005 0.012 0.025" friction="1.5 0.02 0.001" condim="4"
              solref="0.004 1" priority="1" rgba="0.1 0.1 0.1 1"/>
      </default>
    </default>
  </default>
  <worldbody>
    <body name="base" childclass="qarm">
      <geom name="base_geom" type="cylinder" size="0.07 0.03" pos="0 0 0.03"/>
      <body name="yaw_link" gravcomp="1">
        <inertial pos="0 0 0.08" mass="1.0" diaginertia="0.004 0.004 0.002"/>
        <joint name="base_yaw" range="-2.96706 2.96706"/>
        <geom name="yaw_geom" class="qarm_link" fromto="0 0 0.04 0 0 0.14" size="0.045"/>
        <body name="upper_arm" pos="0 0 0.14" quat="0.5341866 -0.5341866 -0.4632976 -0.4632976" gravcomp="1">
          <inertial pos="0.17 0 0" mass="0.5" diaginertia="0.0005 0.005 0.005"/>
          <joint name="shoulder" range="-1.48353 1.48353"/>
          <geom name="upper_arm_geom" class="qarm_link" fromto="0 0 0 0.35355339 0 0"/>
          <body name="elbow_link" pos="0.35355339 0 0" quat="0.9974842 0 0 -0.070889" gravcomp="1">
            <inertial pos="0 0 0" mass="0.1" diaginertia="0.0001 0.0001 0.0001"/>
            <joint name="elbow" range="-1.65806 1.30900"/>
            <geom name="elbow_geom" type="sphere" size="0.035" rgba="0.85 0.85 0.88 1"/>
            <body name="forearm" quat="0.7071068 -0.7071068 0 0" gravcomp="1">
              <inertial pos="0 0 0.2" mass="0.4" diaginertia="0.004 0.004 0.0003"/>
              <joint name="wrist" range="-2.79253 2.79253"/>
              <geom name="forearm_geom" class="qarm_link" size="0.025" fromto="0 0 0.04 0 0 0.30"/>
              <geom name="palm" type="box" size="0.05 0.02 0.012" pos="0 0 0.335"/>
              <site name="tool" pos="0 0 0.40" size="0.005" rgba="1 0 0 1" group="3"/>
              <camera name="wrist" pos="0 0.045 0.33" xyaxes="1 0 0 0 -1 -0.3" fovy="80"/>
              <body name="finger_l" pos="0 0 0.375" gravcomp="1">
                <inertial pos="0.04 0 0" mass="0.02" diaginertia="0.00001 0.00001 0.00001"/>
                <joint name="finger_l" class="qarm_finger"/>
                <geom name="finger_l_geom" class="qarm_finger" pos="0.045 0 0"/>
              </body>
              <body name="finger_r" pos="0 0 0.375" gravcomp="1">
                <inertial pos="-0.04 0 0" mass="0.02" diaginertia="0.00001 0.00001 0.00001"/>
                <joint name="finger_r" class="qarm_finger" axis="1 0 0"/>
                <geom name="finger_r_geom" class="qarm_finger" pos="-0.045 0 0"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <equality>
    <joint joint1="finger_r" joint2="finger_l" polycoef="0 1 0 0 0"/>
  </equality>
  <actuator>
    <position class="qarm" name="base_yaw" joint="base_yaw" ctrlrange="-2.96706 2.96706"/>
    <position class="qarm" name="shoulder" joint="shoulder" ctrlrange="-1.48353 1.48353"/>
    <position class="qarm" name="elbow" joint="elbow" ctrlrange="-1.65806 1.30900"/>
    <position class="qarm" name="wrist" joint="wrist" ctrlrange="-2.79253 2.79253" kp="100" kv="5"/>
    <position class="qarm" name="gripper" joint="finger_l" ctrlrange="0 0.035" kp="500" kv="10" forcerange="-8 8"/>
  </actuator>
</mujoco>
