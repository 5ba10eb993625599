<!-- insert_square: a square peg (3 cm, free body, standing upright) and a fixed square hole
     (3.5 cm opening, 4 cm deep) made of four walls. The fixture frame sits on the table top
     at the hole centre; the environment moves it per placement. -->
<mujoco model="insert_square">
  <include file="common.xml"/>
  <default>
    <default class="wall">
      <geom type="box" rgba="0.35 0.45 0.75 1" contype="1" conaffinity="1" friction="0.6 0.01 0.001"/>
    </default>
  </default>
  <worldbody>
    <body name="fixture" pos="0.08 0 0">
      <geom name="wall_px" class="wall" size="0.006 0.0235 0.02" pos="0.0235 0 0.02"/>
      <geom name="wall_nx" class="wall" size="0.006 0.0235 0.02" pos="-0.0235 0 0.02"/>
      <geom name="wall_py" class="wall" size="0.0175 0.006 0.02" pos="0 0.0235 0.02"/>
      <geom name="wall_ny" class="wall" size="0.0175 0.006 0.02" pos="0 -0.0235 0.02"/>
    </body>
    <body name="peg" pos="-0.08 0 0.04">
      <freejoint name="peg_free"/>
      <geom name="peg" class="object" type="box" size="0.015 0.015 0.04" mass="0.06" rgba="0.9 0.6 0.1 1"/>
    </body>
  </worldbody>
</mujoco>
