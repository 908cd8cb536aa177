<mujoco model="arm2_test">
  <worldbody>
    <body name="base" pos="0.1 -0.2 0.3" quat="0.9238795 0 0 0.3826834">
      <body name="link1" pos="0 0 0.05">
        <joint name="j1" axis="0 0 1"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02"/>
        <body name="link2" pos="0.3 0 0" quat="0.7071068 0.7071068 0 0">
          <joint name="j2" axis="0 0 1"/>
          <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.02"/>
          <body name="link3" pos="0.25 0 0" quat="0.5 0.5 -0.5 0.5">
            <joint name="j3" axis="0 1 0"/>
            <geom type="box" size="0.02 0.02 0.02"/>
            <site name="tool" pos="0.05 0.01 -0.02" quat="0.7071068 0 0.7071068 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
