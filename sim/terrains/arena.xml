<!--
  Base of the minequad locomotion test arenas: physics options, sky, light and
  materials. minequad.robot.arena adds the terrain (plane, height field or boxes)
  and dm_control.mjcf attaches the robots.
-->
<mujoco model="arena">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="pyramidal"/>
  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
    <global offwidth="1280" offheight="720"/>
  </visual>
  <default>
    <default class="terrain">
      <!-- rock and compacted ground; priority 2 so the ground's friction wins over the toes' -->
      <geom group="0" contype="1" conaffinity="1" friction="0.9 0.01 0.0002" priority="2"
            solref="0.005 1" solimp="0.95 0.99 0.001 0.5 2" material="ground_mat"/>
    </default>
  </default>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.4 0.5 0.6" rgb2="0.1 0.1 0.12" width="256" height="256"/>
    <texture name="ground_tex" type="2d" builtin="checker" rgb1="0.42 0.38 0.33" rgb2="0.36 0.33 0.29"
             width="256" height="256" mark="edge" markrgb="0.3 0.28 0.25"/>
    <material name="ground_mat" texture="ground_tex" texrepeat="1 1" texuniform="true" reflectance="0"/>
    <material name="tie_mat" rgba="0.35 0.22 0.12 1"/>
    <material name="mud_mat" texture="ground_tex" texrepeat="1 1" texuniform="true" rgba="0.45 0.35 0.25 1"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 20" dir="0.2 0.1 -1" directional="true" diffuse="0.7 0.7 0.7" castshadow="false"/>
  </worldbody>
</mujoco>
