<!-- stack_blocks: put block A (red, 4 cm) on block B (green, 5 cm). Both are free bodies. -->
<mujoco model="stack_blocks">
  <include file="common.xml"/>
  <worldbody>
    <body name="block_a" pos="-0.08 0 0.02">
      <freejoint name="block_a_free"/>
      <geom name="block_a" class="object" type="box" size="0.02 0.02 0.02" mass="0.05" rgba="0.85 0.2 0.2 1"/>
    </body>
    <body name="block_b" pos="0.08 0 0.025">
      <freejoint name="block_b_free"/>
      <geom name="block_b" class="object" type="box" size="0.025 0.025 0.025" mass="0.12" rgba="0.2 0.7 0.3 1"/>
    </body>
  </worldbody>
</mujoco>
