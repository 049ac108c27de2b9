<!-- Defaults are written out on each element: robosuite merges bodies, not <default>.
     A wooden wine rack: a low plinth with a ring holder on top that takes one bottle
     upright; the top region is the plinth's top inside the ring. -->
<mujoco model="wine_rack">
  <worldbody>
    <body>
      <body name="object">
        <geom group="0" name="plinth" type="box" pos="0 0 0" size="0.065 0.065 0.03" rgba="0.45 0.28 0.15 1" condim="4" friction="1 0.005 0.0001" density="600"/>
        <geom group="0" name="post_a" type="box" pos="0.05 0.05 0.05" size="0.008 0.008 0.02" rgba="0.38 0.23 0.12 1" condim="4" friction="1 0.005 0.0001" density="600"/>
        <geom group="0" name="post_b" type="box" pos="-0.05 0.05 0.05" size="0.008 0.008 0.02" rgba="0.38 0.23 0.12 1" condim="4" friction="1 0.005 0.0001" density="600"/>
        <geom group="0" name="post_c" type="box" pos="0.05 -0.05 0.05" size="0.008 0.008 0.02" rgba="0.38 0.23 0.12 1" condim="4" friction="1 0.005 0.0001" density="600"/>
        <geom group="0" name="post_d" type="box" pos="-0.05 -0.05 0.05" size="0.008 0.008 0.02" rgba="0.38 0.23 0.12 1" condim="4" friction="1 0.005 0.0001" density="600"/>
        <geom group="0" name="rail_x0" type="box" pos="0 0.05 0.066" size="0.058 0.006 0.004" rgba="0.38 0.23 0.12 1" condim="4" friction="1 0.005 0.0001" density="600"/>
        <geom group="0" name="rail_x1" type="box" pos="0 -0.05 0.066" size="0.058 0.006 0.004" rgba="0.38 0.23 0.12 1" condim="4" friction="1 0.005 0.0001" density="600"/>
        <geom group="0" name="rail_y0" type="box" pos="0.05 0 0.066" size="0.006 0.058 0.004" rgba="0.38 0.23 0.12 1" condim="4" friction="1 0.005 0.0001" density="600"/>
        <geom group="0" name="rail_y1" type="box" pos="-0.05 0 0.066" size="0.006 0.058 0.004" rgba="0.38 0.23 0.12 1" condim="4" friction="1 0.005 0.0001" density="600"/>
        <site name="top_region" pos="0 0 0.0305" size="0.03 0.03 0.001" type="box" rgba="0 0 0 0"/>
      </body>
      <site rgba="0 0 0 0" size="0.005" pos="0 0 -0.03" name="bottom_site"/>
      <site rgba="0 0 0 0" size="0.005" pos="0 0 0.07" name="top_site"/>
      <site rgba="0 0 0 0" size="0.005" pos="0.065 0.065 0" name="horizontal_radius_site"/>
    </body>
  </worldbody>
</mujoco>
