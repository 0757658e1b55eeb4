<!--
  The Vision 60 on its own, for viewing (give this file to MuJoCo's viewer: python -m mujoco.viewer).
  A floor and a light around vision60.xml, which carries no free joint (a minequad World adds one when it
  attaches the robot to an arena): here it is attached inside a free body whose origin is the trunk's,
  0.47 m up, so that the home keyframe stands it on the floor. Without minequad's controller the joint
  impedance holds only the pose, not the weight: it sinks into a crouch.
-->
<mujoco model="vision60 scene">
  <statistic center="0 0 0.3" extent="1.2"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="-130" elevation="-20"/>
  </visual>

  <asset>
    <model name="vision60" file="vision60.xml"/>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3"
             markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5" reflectance="0.2"/>
  </asset>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" size="0 0 0.05" type="plane" material="groundplane"/>
    <body name="base" pos="0 0 0.47">
      <freejoint/>
      <attach model="vision60" body="trunk" prefix="vision60/"/>
    </body>
  </worldbody>
</mujoco>
