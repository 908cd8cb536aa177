<!--
  barrierflow scene: QArm table cleanup with a wall (plane) barrier.
  Includes the robot (qarm.xml); adds the table (floor plane at z = 0, the arm base on it),
  lights, the front camera, two cylinders (free joints) to put into a bin (static, moved per
  episode by the environment), and the keep-out slab: a visual-only translucent box
  (contype = conaffinity = 0) marking the half-space beyond the wall plane, where a person
  works. The barrier itself is h = <n, p_tool> - d from the recipe; the slab only shows it.
-->
<mujoco model="qarm_table_cleanup">
  <include file="qarm.xml"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
  </visual>
  <default>
    <default class="object">
      <geom type="cylinder" size="0.018 0.025" contype="1" conaffinity="3" condim="4"
            friction="1.5 0.02 0.001" solref="0.004 1" density="600"/>
    </default>
    <default class="bin">
      <geom type="box" contype="1" conaffinity="3" rgba="0.3 0.35 0.6 1"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.6 0.6 0.6" rgb2="0.52 0.52 0.52"
             width="64" height="64"/>
    <material name="table" texture="grid" texrepeat="10 10"/>
  </asset>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1" diffuse="0.6 0.6 0.6"/>
    <geom name="table" type="plane" size="0.8 0.8 0.01" material="table" contype="1" conaffinity="3"/>
    <camera name="front" pos="1.0 0 0.75" xyaxes="0 1 0 -0.6 0 0.8" fovy="50"/>
    <body name="can_red" pos="0.1 -0.2 0.025">
      <freejoint name="can_red"/>
      <geom name="can_red" class="object" rgba="0.85 0.15 0.1 1"/>
    </body>
    <body name="can_yellow" pos="0.0 -0.22 0.025">
      <freejoint name="can_yellow"/>
      <geom name="can_yellow" class="object" rgba="0.9 0.8 0.1 1"/>
    </body>
    <body name="bin" pos="0.05 0.22 0">
      <geom class="bin" size="0.065 0.065 0.003" pos="0 0 0.003"/>
      <geom class="bin" size="0.004 0.065 0.02" pos="0.065 0 0.02"/>
      <geom class="bin" size="0.004 0.065 0.02" pos="-0.065 0 0.02"/>
      <geom class="bin" size="0.065 0.004 0.02" pos="0 0.065 0.02"/>
      <geom class="bin" size="0.065 0.004 0.02" pos="0 -0.065 0.02"/>
    </body>
    <body name="keep_out" mocap="true" pos="0.5 0 0.3">
      <geom name="keep_out" type="box" size="0.002 0.5 0.25" contype="0" conaffinity="0"
            rgba="1 0.1 0.1 0.15" group="1"/>
    </body>
  </worldbody>
</mujoco>
