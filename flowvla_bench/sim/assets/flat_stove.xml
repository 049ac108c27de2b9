<!-- Defaults are written out on each element: robosuite merges bodies, not <default>.
     A flat electric stove: a low box with one burner (the cook region) and a knob on its
     top at the front corner (local +x, +y), turning about the vertical. Knob angle > 0.5 rad
     reads TurnOn. -->
<mujoco model="flat_stove">
  <worldbody>
    <body>
      <body name="object">
        <geom group="0" name="base" type="box" pos="0 0 0" size="0.1 0.1 0.015" rgba="0.22 0.22 0.24 1" condim="4" friction="1 0.005 0.0001" density="800"/>
        <geom group="0" name="burner" type="cylinder" pos="0 0 0.0155" size="0.065 0.001" rgba="0.35 0.07 0.05 1" condim="4" friction="1 0.005 0.0001" density="800"/>
        <site name="cook_region" pos="-0.01 -0.01 0.017" size="0.07 0.07 0.001" type="box" rgba="0 0 0 0"/>
        <!-- The knob turns about the vertical: the gripper closes on its fin and yaws. -->
        <body name="knob" pos="0.07 0.07 0.015">
          <joint name="knob" type="hinge" axis="0 0 1" range="0 1.57" damping="0.05" frictionloss="0.02" limited="true"/>
          <geom group="0" name="knob" type="cylinder" pos="0 0 0.006" size="0.018 0.006" rgba="0.85 0.85 0.85 1" condim="4" friction="1 0.005 0.0001" density="800"/>
          <geom group="0" name="knob_fin" type="box" pos="0 0 0.024" size="0.004 0.02 0.012" rgba="0.85 0.85 0.85 1" condim="4" friction="1.5 0.01 0.0005" density="800"/>
          <geom group="0" name="knob_mark" type="box" pos="0 0.016 0.0365" size="0.0042 0.003 0.0005" rgba="0.8 0.1 0.1 1" condim="4" friction="1 0.005 0.0001" density="800"/>
        </body>
      </body>
      <site rgba="0 0 0 0" size="0.005" pos="0 0 -0.015" name="bottom_site"/>
      <site rgba="0 0 0 0" size="0.005" pos="0 0 0.017" name="top_site"/>
      <site rgba="0 0 0 0" size="0.005" pos="0.1 0.1 0" name="horizontal_radius_site"/>
    </body>
  </worldbody>
</mujoco>
