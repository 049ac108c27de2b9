<!-- Defaults are written out on each element: robosuite merges bodies, not <default>.
     A wooden cabinet with three drawers on slide joints. Front faces local +x.
     Drawer joints: 0 = closed, 0.16 = fully open. Handles are vertical bars on a web,
     3.5 cm proud of the front, so a gripper pointing at the front can close around them. -->
<mujoco model="wooden_cabinet">
  <worldbody>
    <body>
      <body name="object">
        <geom group="0" name="top" pos="0 0 0.135" size="0.09 0.14 0.005" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
        <geom group="0" name="bottom" pos="0 0 -0.135" size="0.09 0.14 0.005" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
        <geom group="0" name="shelf_hi" pos="0 0 0.045" size="0.085 0.13 0.005" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
        <geom group="0" name="shelf_lo" pos="0 0 -0.045" size="0.085 0.13 0.005" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
        <geom group="0" name="left" pos="0 0.135 0" size="0.09 0.005 0.14" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
        <geom group="0" name="right" pos="0 -0.135 0" size="0.09 0.005 0.14" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
        <geom group="0" name="back" pos="-0.085 0 0" size="0.005 0.14 0.14" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
        <site name="top_side" pos="0 0 0.14" size="0.08 0.12 0.001" type="box" rgba="0 0 0 0"/>
        <body name="top_drawer" pos="0 0 0.09">
          <joint name="top_drawer" type="slide" axis="1 0 0" range="0 0.16" damping="8" frictionloss="0.5" armature="0.01" limited="true"/>
          <geom group="0" name="top_floor" pos="0 0 -0.035" size="0.08 0.125 0.003" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="top_wall_l" pos="0 0.122 -0.012" size="0.08 0.003 0.022" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="top_wall_r" pos="0 -0.122 -0.012" size="0.08 0.003 0.022" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="top_wall_b" pos="-0.077 0 -0.012" size="0.003 0.125 0.022" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="top_front" pos="0.085 0 -0.009" size="0.005 0.128 0.029" rgba="0.62 0.42 0.24 1" type="box" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="top_handle_web" pos="0.1045 0 0.0" size="0.0145 0.002 0.02" rgba="0.75 0.75 0.78 1" type="box" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="top_handle" pos="0.125 0 0.0" size="0.006 0.006 0.025" rgba="0.75 0.75 0.78 1" type="box" condim="4" friction="1.5 0.01 0.0005" density="500"/>
          <site name="top_region" pos="0.02 0 -0.032" size="0.05 0.11 0.001" type="box" rgba="0 0 0 0"/>
          <site name="top_handle" pos="0.125 0 0.0" size="0.005" rgba="0 0 0 0"/>
        </body>
        <body name="middle_drawer" pos="0 0 0">
          <joint name="middle_drawer" type="slide" axis="1 0 0" range="0 0.16" damping="8" frictionloss="0.5" armature="0.01" limited="true"/>
          <geom group="0" name="mid_floor" pos="0 0 -0.035" size="0.08 0.125 0.003" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="mid_wall_l" pos="0 0.122 -0.012" size="0.08 0.003 0.022" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="mid_wall_r" pos="0 -0.122 -0.012" size="0.08 0.003 0.022" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="mid_wall_b" pos="-0.077 0 -0.012" size="0.003 0.125 0.022" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="mid_front" pos="0.085 0 -0.009" size="0.005 0.128 0.029" rgba="0.62 0.42 0.24 1" type="box" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="mid_handle_web" pos="0.1045 0 0.0" size="0.0145 0.002 0.02" rgba="0.75 0.75 0.78 1" type="box" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="mid_handle" pos="0.125 0 0.0" size="0.006 0.006 0.025" rgba="0.75 0.75 0.78 1" type="box" condim="4" friction="1.5 0.01 0.0005" density="500"/>
          <site name="middle_region" pos="0.02 0 -0.032" size="0.05 0.11 0.001" type="box" rgba="0 0 0 0"/>
          <site name="middle_handle" pos="0.125 0 0.0" size="0.005" rgba="0 0 0 0"/>
        </body>
        <body name="bottom_drawer" pos="0 0 -0.09">
          <joint name="bottom_drawer" type="slide" axis="1 0 0" range="0 0.16" damping="8" frictionloss="0.5" armature="0.01" limited="true"/>
          <geom group="0" name="bot_floor" pos="0 0 -0.035" size="0.08 0.125 0.003" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="bot_wall_l" pos="0 0.122 -0.012" size="0.08 0.003 0.022" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="bot_wall_r" pos="0 -0.122 -0.012" size="0.08 0.003 0.022" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="bot_wall_b" pos="-0.077 0 -0.012" size="0.003 0.125 0.022" type="box" rgba="0.55 0.36 0.2 1" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="bot_front" pos="0.085 0 -0.009" size="0.005 0.128 0.029" rgba="0.62 0.42 0.24 1" type="box" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="bot_handle_web" pos="0.1045 0 0.0" size="0.0145 0.002 0.02" rgba="0.75 0.75 0.78 1" type="box" condim="4" friction="1 0.005 0.0001" density="500"/>
          <geom group="0" name="bot_handle" pos="0.125 0 0.0" size="0.006 0.006 0.025" rgba="0.75 0.75 0.78 1" type="box" condim="4" friction="1.5 0.01 0.0005" density="500"/>
          <site name="bottom_region" pos="0.02 0 -0.032" size="0.05 0.11 0.001" type="box" rgba="0 0 0 0"/>
          <site name="bottom_handle" pos="0.125 0 0.0" size="0.005" rgba="0 0 0 0"/>
        </body>
      </body>
      <site rgba="0 0 0 0" size="0.005" pos="0 0 -0.14" name="bottom_site"/>
      <site rgba="0 0 0 0" size="0.005" pos="0 0 0.14" name="top_site"/>
      <site rgba="0 0 0 0" size="0.005" pos="0.09 0.14 0" name="horizontal_radius_site"/>
    </body>
  </worldbody>
</mujoco>
