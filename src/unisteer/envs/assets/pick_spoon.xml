<!-- pick_spoon: an elongated spoon (box handle + ellipsoid bowl) on the table. The spoon frame
     origin is the handle centre (the grasp point); its x axis points from handle to bowl.
     "support" is a small block the handle end rests on in tilted placements (parked under the
     table otherwise). -->
<mujoco model="pick_spoon">
  <include file="common.xml"/>
  <worldbody>
    <body name="support" pos="0 0 -0.3">
      <geom name="support" type="box" size="0.015 0.03 0.03" rgba="0.6 0.6 0.65 1"
            contype="1" conaffinity="1"/>
    </body>
    <body name="spoon" pos="0 0 0.006">
      <freejoint name="spoon_free"/>
      <geom name="spoon_handle" class="object" type="box" size="0.06 0.005 0.006" mass="0.03"
            rgba="0.85 0.85 0.9 1"/>
      <geom name="spoon_bowl" class="object" type="ellipsoid" size="0.025 0.018 0.006"
            pos="0.08 0 0" mass="0.02" rgba="0.85 0.85 0.9 1"/>
    </body>
  </worldbody>
</mujoco>
