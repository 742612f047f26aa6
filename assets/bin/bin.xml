<!--
  Collection bin: an open box, 0.36 x 0.36 m inside, rim 0.28 m high, walls 8 mm thick.
  Static (no joint): the scene attaches it beside the arm. Collision class "world rigid"
  (contype 1, conaffinity 6: collides with the arm and with blooms).
-->
<mujoco model="bin">
  <compiler angle="radian"/>
  <default>
    <default class="bin">
      <geom type="box" contype="1" conaffinity="6" condim="3" friction="0.9 0.02 0.001" material="bin_green"/>
    </default>
  </default>
  <asset>
    <material name="bin_green" rgba="0.16 0.42 0.25 1" specular="0.2"/>
    <material name="bin_floor" rgba="0.11 0.3 0.18 1" specular="0.1"/>
  </asset>
  <worldbody>
    <body name="bin" childclass="bin">
      <geom name="floor" size="0.188 0.188 0.006" pos="0 0 0.006" material="bin_floor"/>
      <geom name="wall_px" size="0.004 0.188 0.14" pos="0.184 0 0.14"/>
      <geom name="wall_nx" size="0.004 0.188 0.14" pos="-0.184 0 0.14"/>
      <geom name="wall_py" size="0.18 0.004 0.14" pos="0 0.184 0.14"/>
      <geom name="wall_ny" size="0.18 0.004 0.14" pos="0 -0.184 0.14"/>
      <!-- What counts as "in the bin": the inside volume, for scoring only. -->
      <site name="inside" type="box" size="0.18 0.18 0.14" pos="0 0 0.14" rgba="0 1 0 0.1" group="4"/>
    </body>
  </worldbody>
</mujoco>
