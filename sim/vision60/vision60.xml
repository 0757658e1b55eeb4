<!--
  Ghost Robotics Vision 60, written for minequad from public figures only
  (mass ~51 kg, legs 0.34 m + 0.34 m, toe radius 0.035 m, abduction joints at
  (+-0.3075, +-0.1, 0) m, joint torque <= 87.5 N m). No third-party model file is used.

  Frames: trunk x forward, y left, z up. Leg order FL, RL, FR, RR. Every leg has an
  abduction joint (about x), a hip joint (about y, positive swings the thigh back) and
  a knee joint (about y, negative bends the knee backwards).

  Actuators model the motor drivers of the real robot: a joint impedance loop
  tau = kp (q_des - q) - kd qdot + tau_ff inside MuJoCo at every physics step
  (ctrl = q_des; kp, kd and tau_ff are written into gainprm/biasprm by the
  controller), clamped to +-87.5 N m.

  Geom groups: 2 visual (no collision), 3 collision. Sensor sites use x along the
  sensor's look direction, y left, z up; MuJoCo cameras sit at the same poses,
  rotated so that their -z looks along the site's x.
  The robot carries no free joint: the world adds it to the attachment frame. Standalone viewing:
  scene.xml (floor and light around this file). The spec the code uses: minequad.robot.model.VISION60.
-->
<mujoco model="vision60">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="vision60">
      <joint damping="0.3" armature="0.03" frictionloss="0.2"/>
      <general gaintype="fixed" biastype="affine" gainprm="60" biasprm="0 -60 -1.5"
               forcerange="-87.5 87.5" ctrlrange="-3.2 3.2"/>
      <site group="4" size="0.012" rgba="1 0.3 0 1"/>
      <default class="abduction">
        <joint axis="1 0 0" range="-0.7 0.7"/>
      </default>
      <default class="hip">
        <joint axis="0 1 0" range="-1.4 2.9"/>
      </default>
      <default class="knee">
        <joint axis="0 1 0" range="-2.95 -0.05"/>
      </default>
      <default class="visual">
        <geom group="2" contype="0" conaffinity="0" density="0" material="body_mat"/>
      </default>
      <default class="collision">
        <!-- contype 2 / conaffinity 1: robots hit the world (contype 1) but not themselves or each other -->
        <geom group="3" contype="2" conaffinity="1" density="0" friction="0.6 0.005 0.0001"
              rgba="0.5 0.5 0.8 0.3"/>
        <default class="toe">
          <!-- rubber toe on rock: a few mm of give (5 ms time constant), friction ~0.9 -->
          <geom type="sphere" size="0.035" friction="0.9 0.01 0.0002" solref="0.005 1"
                solimp="0.95 0.99 0.001 0.5 2" priority="1" condim="3"/>
        </default>
      </default>
    </default>
  </default>

  <asset>
    <material name="body_mat" rgba="0.25 0.27 0.3 1"/>
    <material name="leg_mat" rgba="0.15 0.15 0.17 1"/>
    <material name="toe_mat" rgba="0.05 0.05 0.05 1"/>
    <material name="payload_mat" rgba="0.8 0.55 0.1 1"/>
    <material name="sensor_mat" rgba="0.1 0.1 0.1 1"/>
  </asset>

  <worldbody>
    <body name="trunk" childclass="vision60">
      <!-- 40.0 kg of trunk and payload; inertia a bit under a uniform box (batteries sit low and central) -->
      <inertial pos="0 0 0" mass="40.0" diaginertia="0.30 1.90 2.00"/>
      <geom name="trunk_collision" class="collision" type="box" size="0.415 0.125 0.095"/>
      <geom name="payload_collision" class="collision" type="box" size="0.16 0.1 0.04" pos="0.03 0 0.135"/>
      <geom name="trunk_visual" class="visual" type="box" size="0.415 0.125 0.095"/>
      <geom name="front_bumper" class="visual" type="box" size="0.012 0.11 0.08" pos="0.418 0 0"
            material="sensor_mat"/>
      <geom name="payload_visual" class="visual" type="box" size="0.16 0.1 0.04" pos="0.03 0 0.135"
            material="payload_mat"/>
      <!-- Ouster OS-1 64 on top of the payload (85 mm diameter, 73 mm tall) -->
      <geom name="lidar_visual" class="visual" type="cylinder" size="0.0425 0.0365" pos="0.05 0 0.2115"
            material="sensor_mat"/>
      <geom name="zed_visual" class="visual" type="box" size="0.012 0.062 0.0135" pos="0.442 0 0.05"
            material="sensor_mat"/>
      <geom name="boson_visual" class="visual" type="box" size="0.012 0.0125 0.0125" pos="0.442 0 0.0"
            material="sensor_mat"/>
      <geom name="t265_visual" class="visual" type="box" size="0.0062 0.054 0.0125" pos="0.436 0 -0.05"
            material="sensor_mat"/>

      <site name="imu" pos="0 0 0"/>
      <site name="lidar" pos="0.05 0 0.2115"/>
      <site name="zed_left" pos="0.455 0.0315 0.05"/>
      <site name="zed_right" pos="0.455 -0.0315 0.05"/>
      <site name="boson" pos="0.455 0 0.0"/>
      <site name="t265" pos="0.443 0 -0.05"/>
      <!-- pmd pico flexx at the front corners, 35 deg outward and 30 deg down (look at the floor ahead) -->
      <site name="tof_left" pos="0.425 0.1 -0.04" quat="0.9212 -0.0778 0.2468 0.2905"/>
      <site name="tof_right" pos="0.425 -0.1 -0.04" quat="0.9212 0.0778 0.2468 -0.2905"/>

      <!-- ZED Mini: 85 x 54 deg at 720p; FLIR Boson 640 with a ~50 deg lens: 40 deg vertical -->
      <camera name="zed_left" pos="0.455 0.0315 0.05" xyaxes="0 -1 0 0 0 1" fovy="54"/>
      <camera name="zed_right" pos="0.455 -0.0315 0.05" xyaxes="0 -1 0 0 0 1" fovy="54"/>
      <camera name="boson" pos="0.455 0 0.0" xyaxes="0 -1 0 0 0 1" fovy="40"/>
      <light name="headlight" pos="0.45 0 0.02" dir="1 0 -0.15" type="spot" cutoff="50" exponent="3"
             diffuse="1 1 0.95" specular="0.2 0.2 0.2" attenuation="1 0.05 0.01" castshadow="false"/>

      <body name="FL_hip" pos="0.3075 0.1 0">
        <inertial pos="0 0.06 0" mass="1.5" diaginertia="0.003 0.004 0.003"/>
        <joint name="FL_abduction" class="abduction"/>
        <geom class="visual" type="cylinder" size="0.05 0.04" pos="0 0.07 0" zaxis="0 1 0" material="leg_mat"/>
        <body name="FL_thigh" pos="0 0.12 0">
          <inertial pos="0 0 -0.1" mass="0.9" diaginertia="0.012 0.012 0.0006"/>
          <joint name="FL_hip" class="hip"/>
          <geom class="visual" type="capsule" size="0.03" fromto="0 0 0 0 0 -0.34" material="leg_mat"/>
          <geom class="collision" type="capsule" size="0.03" fromto="0 0 -0.04 0 0 -0.32"/>
          <body name="FL_shank" pos="0 0 -0.34">
            <inertial pos="0 0 -0.15" mass="0.35" diaginertia="0.004 0.004 0.0002"/>
            <joint name="FL_knee" class="knee"/>
            <geom class="visual" type="capsule" size="0.016" fromto="0 0 0 0 0 -0.34" material="leg_mat"/>
            <geom class="collision" type="capsule" size="0.016" fromto="0 0 -0.03 0 0 -0.27"/>
            <geom name="FL_toe" class="toe" pos="0 0 -0.34"/>
            <geom class="visual" type="sphere" size="0.035" pos="0 0 -0.34" material="toe_mat"/>
            <site name="FL_foot" pos="0 0 -0.34"/>
          </body>
        </body>
      </body>

      <body name="RL_hip" pos="-0.3075 0.1 0">
        <inertial pos="0 0.06 0" mass="1.5" diaginertia="0.003 0.004 0.003"/>
        <joint name="RL_abduction" class="abduction"/>
        <geom class="visual" type="cylinder" size="0.05 0.04" pos="0 0.07 0" zaxis="0 1 0" material="leg_mat"/>
        <body name="RL_thigh" pos="0 0.12 0">
          <inertial pos="0 0 -0.1" mass="0.9" diaginertia="0.012 0.012 0.0006"/>
          <joint name="RL_hip" class="hip"/>
          <geom class="visual" type="capsule" size="0.03" fromto="0 0 0 0 0 -0.34" material="leg_mat"/>
          <geom class="collision" type="capsule" size="0.03" fromto="0 0 -0.04 0 0 -0.32"/>
          <body name="RL_shank" pos="0 0 -0.34">
            <inertial pos="0 0 -0.15" mass="0.35" diaginertia="0.004 0.004 0.0002"/>
            <joint name="RL_knee" class="knee"/>
            <geom class="visual" type="capsule" size="0.016" fromto="0 0 0 0 0 -0.34" material="leg_mat"/>
            <geom class="collision" type="capsule" size="0.016" fromto="0 0 -0.03 0 0 -0.27"/>
            <geom name="RL_toe" class="toe" pos="0 0 -0.34"/>
            <geom class="visual" type="sphere" size="0.035" pos="0 0 -0.34" material="toe_mat"/>
            <site name="RL_foot" pos="0 0 -0.34"/>
          </body>
        </body>
      </body>

      <body name="FR_hip" pos="0.3075 -0.1 0">
        <inertial pos="0 -0.06 0" mass="1.5" diaginertia="0.003 0.004 0.003"/>
        <joint name="FR_abduction" class="abduction"/>
        <geom class="visual" type="cylinder" size="0.05 0.04" pos="0 -0.07 0" zaxis="0 1 0" material="leg_mat"/>
        <body name="FR_thigh" pos="0 -0.12 0">
          <inertial pos="0 0 -0.1" mass="0.9" diaginertia="0.012 0.012 0.0006"/>
          <joint name="FR_hip" class="hip"/>
          <geom class="visual" type="capsule" size="0.03" fromto="0 0 0 0 0 -0.34" material="leg_mat"/>
          <geom class="collision" type="capsule" size="0.03" fromto="0 0 -0.04 0 0 -0.32"/>
          <body name="FR_shank" pos="0 0 -0.34">
            <inertial pos="0 0 -0.15" mass="0.35" diaginertia="0.004 0.004 0.0002"/>
            <joint name="FR_knee" class="knee"/>
            <geom class="visual" type="capsule" size="0.016" fromto="0 0 0 0 0 -0.34" material="leg_mat"/>
            <geom class="collision" type="capsule" size="0.016" fromto="0 0 -0.03 0 0 -0.27"/>
            <geom name="FR_toe" class="toe" pos="0 0 -0.34"/>
            <geom class="visual" type="sphere" size="0.035" pos="0 0 -0.34" material="toe_mat"/>
            <site name="FR_foot" pos="0 0 -0.34"/>
          </body>
        </body>
      </body>

      <body name="RR_hip" pos="-0.3075 -0.1 0">
        <inertial pos="0 -0.06 0" mass="1.5" diaginertia="0.003 0.004 0.003"/>
        <joint name="RR_abduction" class="abduction"/>
        <geom class="visual" type="cylinder" size="0.05 0.04" pos="0 -0.07 0" zaxis="0 1 0" material="leg_mat"/>
        <body name="RR_thigh" pos="0 -0.12 0">
          <inertial pos="0 0 -0.1" mass="0.9" diaginertia="0.012 0.012 0.0006"/>
          <joint name="RR_hip" class="hip"/>
          <geom class="visual" type="capsule" size="0.03" fromto="0 0 0 0 0 -0.34" material="leg_mat"/>
          <geom class="collision" type="capsule" size="0.03" fromto="0 0 -0.04 0 0 -0.32"/>
          <body name="RR_shank" pos="0 0 -0.34">
            <inertial pos="0 0 -0.15" mass="0.35" diaginertia="0.004 0.004 0.0002"/>
            <joint name="RR_knee" class="knee"/>
            <geom class="visual" type="capsule" size="0.016" fromto="0 0 0 0 0 -0.34" material="leg_mat"/>
            <geom class="collision" type="capsule" size="0.016" fromto="0 0 -0.03 0 0 -0.27"/>
            <geom name="RR_toe" class="toe" pos="0 0 -0.34"/>
            <geom class="visual" type="sphere" size="0.035" pos="0 0 -0.34" material="toe_mat"/>
            <site name="RR_foot" pos="0 0 -0.34"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general name="FL_abduction" joint="FL_abduction" class="vision60"/>
    <general name="FL_hip" joint="FL_hip" class="vision60"/>
    <general name="FL_knee" joint="FL_knee" class="vision60"/>
    <general name="RL_abduction" joint="RL_abduction" class="vision60"/>
    <general name="RL_hip" joint="RL_hip" class="vision60"/>
    <general name="RL_knee" joint="RL_knee" class="vision60"/>
    <general name="FR_abduction" joint="FR_abduction" class="vision60"/>
    <general name="FR_hip" joint="FR_hip" class="vision60"/>
    <general name="FR_knee" joint="FR_knee" class="vision60"/>
    <general name="RR_abduction" joint="RR_abduction" class="vision60"/>
    <general name="RR_hip" joint="RR_hip" class="vision60"/>
    <general name="RR_knee" joint="RR_knee" class="vision60"/>
  </actuator>

  <!-- home: standing with the trunk 0.47 m above the ground (RobotConfig's gait.stand_height), toes under
       the hips. No free-joint values: scene.xml shows it on a floor; the World drops model keyframes when it
       attaches robots and sets the same pose from the spec's inverse kinematics. -->
  <keyframe>
    <key name="home" qpos="0 0.876681 -1.753362 0 0.876681 -1.753362 0 0.876681 -1.753362 0 0.876681 -1.753362"
         ctrl="0 0.876681 -1.753362 0 0.876681 -1.753362 0 0.876681 -1.753362 0 0.876681 -1.753362"/>
  </keyframe>
</mujoco>
