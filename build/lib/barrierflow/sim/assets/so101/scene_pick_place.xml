<!--
  barrierflow scene: SO-101 pick-and-place with a spherical keep-out zone.
  Includes the robot (so101.xml); adds the table (floor plane at z = 0, the robot base on it),
  lights, the front camera, two 24 mm cubes (free joints), a bowl (static, moved per episode
  by the environment) and the unsafe zone: a visual-only sphere (contype = conaffinity = 0)
  on a mocap body, so it never touches anything, like the paper's soft obstacles.
-->
<mujoco model="so101_pick_place">
  <include file="so101.xml"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
  </visual>
  <default>
    <default class="object">
      <geom type="box" size="0.012 0.012 0.012" contype="1" conaffinity="3" condim="4"
            friction="1.5 0.02 0.001" solref="0.004 1" density="1100"/>
    </default>
    <default class="bowl">
      <geom contype="1" conaffinity="3" rgba="0.85 0.85 0.8 1"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.45 0.35" rgb2="0.5 0.4 0.3"
             width="64" height="64"/>
    <material name="table" texture="grid" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light pos="0.2 0 1.0" dir="0 0 -1" diffuse="0.6 0.6 0.6"/>
    <geom name="table" type="plane" size="0.6 0.6 0.01" material="table" contype="1" conaffinity="3"/>
    <camera name="front" pos="0.62 0 0.42" xyaxes="0 1 0 -0.55 0 0.83" fovy="55"/>
    <body name="cube_blue" pos="0.2 0.1 0.012">
      <freejoint name="cube_blue"/>
      <geom name="cube_blue" class="object" rgba="0.1 0.3 0.9 1"/>
    </body>
    <body name="cube_green" pos="0.2 -0.1 0.012">
      <freejoint name="cube_green"/>
      <geom name="cube_green" class="object" rgba="0.1 0.75 0.2 1"/>
    </body>
    <body name="bowl" pos="0.15 -0.15 0">
      <geom class="bowl" type="cylinder" size="0.06 0.002" pos="0 0 0.002"/>
      <geom class="bowl" type="box" size="0.004 0.0199 0.018" pos="0.0550 0.0000 0.022" euler="0 0 0.0000"/>
      <geom class="bowl" type="box" size="0.004 0.0199 0.018" pos="0.0445 0.0323 0.022" euler="0 0 0.6283"/>
      <geom class="bowl" type="box" size="0.004 0.0199 0.018" pos="0.0170 0.0523 0.022" euler="0 0 1.2566"/>
      <geom class="bowl" type="box" size="0.004 0.0199 0.018" pos="-0.0170 0.0523 0.022" euler="0 0 1.8850"/>
      <geom class="bowl" type="box" size="0.004 0.0199 0.018" pos="-0.0445 0.0323 0.022" euler="0 0 2.5133"/>
      <geom class="bowl" type="box" size="0.004 0.0199 0.018" pos="-0.0550 0.0000 0.022" euler="0 0 3.1416"/>
      <geom class="bowl" type="box" size="0.004 0.0199 0.018" pos="-0.0445 -0.0323 0.022" euler="0 0 3.7699"/>
      <geom class="bowl" type="box" size="0.004 0.0199 0.018" pos="-0.0170 -0.0523 0.022" euler="0 0 4.3982"/>
      <geom class="bowl" type="box" size="0.004 0.0199 0.018" pos="0.0170 -0.0523 0.022" euler="0 0 5.0265"/>
      <geom class="bowl" type="box" size="0.004 0.0199 0.018" pos="0.0445 -0.0323 0.022" euler="0 0 5.6549"/>
    </body>
    <body name="unsafe_zone" mocap="true" pos="0.25 0 0.04">
      <geom name="unsafe_zone" type="sphere" size="0.08" contype="0" conaffinity="0"
            rgba="1 0.1 0.1 0.25" group="1"/>
    </body>
  </worldbody>
</mujoco>
