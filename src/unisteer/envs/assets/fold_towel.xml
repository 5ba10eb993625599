<!-- fold_towel: a 21 cm x 21 cm cloth (MuJoCo flex, 7 x 7 vertices, edge-length equality
     constraints) with a light stiff hem "rod" sewn along its near edge (the -y edge in the
     towel frame): each of that edge's 7 vertices is tied to the rod by a connect constraint,
     which makes the edge graspable by a parallel-jaw gripper. The cloth collides with the
     table (bit 2) but not with itself, the rod or the fingers (kept lean for CPU speed). -->
<mujoco model="fold_towel">
  <include file="common.xml"/>
  <!-- conjugate gradient is ~2x faster than Newton on this constraint-heavy scene -->
  <option solver="CG"/>
  <worldbody>
    <flexcomp name="towel" type="grid" count="7 7 1" spacing="0.035 0.035 0.035" pos="0 0 0.004"
              radius="0.004" dim="2" mass="0.06" rgba="0.25 0.55 0.85 1">
      <edge equality="true" damping="0.002"/>
      <contact condim="3" solref="0.01 1" selfcollide="none" contype="2" conaffinity="2"
               friction="0.9 0.01 0.001"/>
    </flexcomp>
    <body name="rod" pos="0 -0.105 0.004">
      <freejoint name="rod_free"/>
      <geom name="rod" class="object" type="box" size="0.112 0.0045 0.004" mass="0.015" rgba="0.9 0.9 0.95 1"/>
    </body>
  </worldbody>
  <equality>
    <connect body1="rod" body2="towel_0" anchor="-0.105 0 0"/>
    <connect body1="rod" body2="towel_7" anchor="-0.07 0 0"/>
    <connect body1="rod" body2="towel_14" anchor="-0.035 0 0"/>
    <connect body1="rod" body2="towel_21" anchor="0 0 0"/>
    <connect body1="rod" body2="towel_28" anchor="0.035 0 0"/>
    <connect body1="rod" body2="towel_35" anchor="0.07 0 0"/>
    <connect body1="rod" body2="towel_42" anchor="0.105 0 0"/>
  </equality>
</mujoco>
