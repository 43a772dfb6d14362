<!-- Unitree Go1, written for dippest-jax from published figures (Unitree's go1 URDF values:
     link lengths, joint axes and ranges, masses, torque limits). Primitive geoms only.
     Collision groups: floor and feet (contype/conaffinity 1) touch each other; trunk and leg
     geoms (2) touch only obstacles (2), so obstacle contact is detected without floor drag. -->
<mujoco model="go1">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.004" iterations="4" ls_iterations="8">
    <flag eulerdamp="disable"/>
  </option>
  <default>
    <joint damping="0.5" armature="0.01" frictionloss="0.1"/>
    <geom contype="2" conaffinity="2" friction="0.8 0.02 0.01" rgba="0.15 0.15 0.18 1"/>
    <position kp="40" kv="1.0"/>
    <default class="hip">
      <joint axis="1 0 0" range="-0.863 0.863" actuatorfrcrange="-23.7 23.7"/>
    </default>
    <default class="thigh">
      <joint axis="0 1 0" range="-0.686 4.501" actuatorfrcrange="-23.7 23.7"/>
    </default>
    <default class="calf">
      <joint axis="0 1 0" range="-2.818 -0.888" actuatorfrcrange="-35.55 35.55"/>
    </default>
    <default class="foot">
      <geom type="sphere" size="0.02" pos="0 0 -0.213" contype="1" conaffinity="1"
            friction="0.9 0.02 0.01" rgba="0.1 0.1 0.1 1"/>
    </default>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.05" contype="1" conaffinity="1" rgba="0.8 0.8 0.8 1"/>
    <body name="trunk" pos="0 0 0.32">
      <freejoint name="root"/>
      <inertial pos="0.0112 0.0045 -0.0006" mass="5.204"
                diaginertia="0.0168 0.0630 0.0717"/>
      <geom name="trunk" type="box" size="0.1881 0.04675 0.057"/>
      <site name="head_camera" pos="0.28 0 0.05" euler="0 0.1745 0"/>
      <!-- legs: FR, FL, RR, RL; hip at (+-0.1881, +-0.04675, 0), thigh offset 0.08 sideways -->
      <body name="FR_hip" pos="0.1881 -0.04675 0">
        <inertial pos="-0.0054 0.0019 -0.0002" mass="0.680" diaginertia="0.00047 0.00081 0.00055"/>
        <joint name="FR_hip" class="hip"/>
        <body name="FR_thigh" pos="0 -0.08 0">
          <inertial pos="-0.0037 0.0222 -0.0278" mass="1.009" diaginertia="0.0055 0.0052 0.0011"/>
          <joint name="FR_thigh" class="thigh"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.213" size="0.02"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial pos="0.0067 0 -0.1176" mass="0.196" diaginertia="0.0014 0.0014 0.00003"/>
            <joint name="FR_calf" class="calf"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.19" size="0.013"/>
            <geom name="FR_foot" class="foot"/>
          </body>
        </body>
      </body>
      <body name="FL_hip" pos="0.1881 0.04675 0">
        <inertial pos="-0.0054 -0.0019 -0.0002" mass="0.680" diaginertia="0.00047 0.00081 0.00055"/>
        <joint name="FL_hip" class="hip"/>
        <body name="FL_thigh" pos="0 0.08 0">
          <inertial pos="-0.0037 -0.0222 -0.0278" mass="1.009" diaginertia="0.0055 0.0052 0.0011"/>
          <joint name="FL_thigh" class="thigh"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.213" size="0.02"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial pos="0.0067 0 -0.1176" mass="0.196" diaginertia="0.0014 0.0014 0.00003"/>
            <joint name="FL_calf" class="calf"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.19" size="0.013"/>
            <geom name="FL_foot" class="foot"/>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.1881 -0.04675 0">
        <inertial pos="0.0054 0.0019 -0.0002" mass="0.680" diaginertia="0.00047 0.00081 0.00055"/>
        <joint name="RR_hip" class="hip"/>
        <body name="RR_thigh" pos="0 -0.08 0">
          <inertial pos="-0.0037 0.0222 -0.0278" mass="1.009" diaginertia="0.0055 0.0052 0.0011"/>
          <joint name="RR_thigh" class="thigh"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.213" size="0.02"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial pos="0.0067 0 -0.1176" mass="0.196" diaginertia="0.0014 0.0014 0.00003"/>
            <joint name="RR_calf" class="calf"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.19" size="0.013"/>
            <geom name="RR_foot" class="foot"/>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.1881 0.04675 0">
        <inertial pos="0.0054 -0.0019 -0.0002" mass="0.680" diaginertia="0.00047 0.00081 0.00055"/>
        <joint name="RL_hip" class="hip"/>
        <body name="RL_thigh" pos="0 0.08 0">
          <inertial pos="-0.0037 -0.0222 -0.0278" mass="1.009" diaginertia="0.0055 0.0052 0.0011"/>
          <joint name="RL_thigh" class="thigh"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.213" size="0.02"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial pos="0.0067 0 -0.1176" mass="0.196" diaginertia="0.0014 0.0014 0.00003"/>
            <joint name="RL_calf" class="calf"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.19" size="0.013"/>
            <geom name="RL_foot" class="foot"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="FR_hip" joint="FR_hip"/>
    <position name="FR_thigh" joint="FR_thigh"/>
    <position name="FR_calf" joint="FR_calf"/>
    <position name="FL_hip" joint="FL_hip"/>
    <position name="FL_thigh" joint="FL_thigh"/>
    <position name="FL_calf" joint="FL_calf"/>
    <position name="RR_hip" joint="RR_hip"/>
    <position name="RR_thigh" joint="RR_thigh"/>
    <position name="RR_calf" joint="RR_calf"/>
    <position name="RL_hip" joint="RL_hip"/>
    <position name="RL_thigh" joint="RL_thigh"/>
    <position name="RL_calf" joint="RL_calf"/>
  </actuator>
  <keyframe>
    <key name="stand" qpos="0 0 0.29 1 0 0 0  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8"
         ctrl="0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8"/>
  </keyframe>
</mujoco>
