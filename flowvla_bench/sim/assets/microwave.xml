<!-- Defaults are written out on each element: robosuite merges bodies, not <default>.
     A large countertop microwave oven. Front faces local +x. The cavity (26 cm wide, 36 cm
     tall, so the arm fits in holding a mug) opens at the front; the door hinges about
     the vertical at the front's -y edge: 0 = closed, up to 2 rad open (swung out towards
     +x). The heating region lies on the cavity floor, towards the front. -->
<mujoco model="microwave">
  <worldbody>
    <body>
      <body name="object">
        <geom group="0" name="floor" type="box" pos="0 0 -0.19" size="0.13 0.18 0.01" rgba="0.85 0.85 0.87 1" condim="4" friction="1 0.005 0.0001" density="300"/>
        <geom group="0" name="roof" type="box" pos="0 0 0.19" size="0.13 0.18 0.01" rgba="0.85 0.85 0.87 1" condim="4" friction="1 0.005 0.0001" density="300"/>
        <geom group="0" name="back" type="box" pos="-0.125 0 0" size="0.005 0.18 0.18" rgba="0.8 0.8 0.82 1" condim="4" friction="1 0.005 0.0001" density="300"/>
        <geom group="0" name="side_neg" type="box" pos="0 -0.175 0" size="0.13 0.005 0.18" rgba="0.85 0.85 0.87 1" condim="4" friction="1 0.005 0.0001" density="300"/>
        <geom group="0" name="side_pos" type="box" pos="0 0.175 0" size="0.13 0.005 0.18" rgba="0.85 0.85 0.87 1" condim="4" friction="1 0.005 0.0001" density="300"/>
        <geom group="0" name="panel" type="box" pos="0 0.15 0" size="0.13 0.02 0.18" rgba="0.2 0.2 0.22 1" condim="4" friction="1 0.005 0.0001" density="300"/>
        <geom group="0" name="display" type="box" pos="0.1305 0.15 0.12" size="0.0005 0.014 0.02" rgba="0.1 0.5 0.2 1" condim="4" friction="1 0.005 0.0001" density="300"/>
        <geom group="0" name="turntable" type="cylinder" pos="0.0 -0.02 -0.1785" size="0.09 0.0015" rgba="0.75 0.82 0.85 1" condim="4" friction="1 0.005 0.0001" density="300"/>
        <site name="heating_region" pos="0.05 -0.02 -0.177" size="0.04 0.08 0.001" type="box" rgba="0 0 0 0"/>
        <body name="door" pos="0.135 -0.18 0">
          <joint name="door" type="hinge" axis="0 0 -1" range="0 2.0" damping="0.1" frictionloss="0.02" limited="true"/>
          <geom group="0" name="door_frame" type="box" pos="0.005 0.155 0" size="0.005 0.155 0.2" rgba="0.3 0.3 0.32 1" condim="4" friction="1 0.005 0.0001" density="300"/>
          <geom group="0" name="door_window" type="box" pos="0.0105 0.14 0.01" size="0.0005 0.11 0.14" rgba="0.08 0.1 0.12 1" condim="4" friction="1 0.005 0.0001" density="300"/>
          <site name="door_hinge" pos="0 0 0" size="0.005" rgba="0 0 0 0"/>
        </body>
      </body>
      <site rgba="0 0 0 0" size="0.005" pos="0 0 -0.2" name="bottom_site"/>
      <site rgba="0 0 0 0" size="0.005" pos="0 0 0.2" name="top_site"/>
      <site rgba="0 0 0 0" size="0.005" pos="0.13 0.18 0" name="horizontal_radius_site"/>
    </body>
  </worldbody>
</mujoco>
