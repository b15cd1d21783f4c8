<!-- EBNN navigation arena (Mitchell & Thrun 1993, Fig. 3a). Sizes and positions here are the
     defaults; envs/navigation.py rewrites them from the task's keyword arguments, by element name. -->
<mujoco model="navigation">
  <!-- implicitfast integrates the servos' damping implicitly, so stiff position servos stay
       stable at this timestep; gravity is irrelevant (no vertical degree of freedom). -->
  <option timestep="0.02" integrator="implicitfast" gravity="0 0 0"/>

  <default>
    <geom contype="0" conaffinity="0" rgba=".7 .7 .7 1"/>
    <default class="solid">
      <geom type="box" contype="0" conaffinity="1" rgba=".45 .45 .5 1"/>
    </default>
    <!-- Critically damped position servos (dampratio=1): with kp=800 on unit mass/inertia,
         omega ~ 28 rad/s, so 25 substeps (0.5 s) settle each move to within ~1e-5. -->
    <default class="servo">
      <position kp="800" dampratio="1"/>
    </default>
  </default>

  <worldbody>
    <light name="light" pos="0 0 4" dir="0 0 -1"/>
    <camera name="top" pos="0 0 4" xyaxes="1 0 0 0 1 0"/>
    <geom name="ground" type="plane" size="1.2 1.2 .1" rgba=".9 .9 .9 1"/>
    <geom name="wall_north" class="solid" pos="0 1.05 .05" size="1.1 .05 .05"/>
    <geom name="wall_south" class="solid" pos="0 -1.05 .05" size="1.1 .05 .05"/>
    <geom name="wall_east" class="solid" pos="1.05 0 .05" size=".05 1.1 .05"/>
    <geom name="wall_west" class="solid" pos="-1.05 0 .05" size=".05 1.1 .05"/>
    <geom name="obstacle" class="solid" pos="-.05 -.05 .05" size=".2 .2 .05" rgba=".6 .3 .3 1"/>
    <geom name="goal" type="cylinder" pos=".55 .55 .001" size=".15 .001" rgba=".3 .7 .3 .6"/>

    <body name="agent" pos="0 0 .05">
      <joint name="root_x" type="slide" axis="1 0 0"/>
      <joint name="root_y" type="slide" axis="0 1 0"/>
      <joint name="root_yaw" type="hinge" axis="0 0 1"/>
      <!-- Unit mass and inertia give every servo the same natural frequency. -->
      <inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>
      <geom name="agent" type="sphere" size=".05" contype="1" conaffinity="0" rgba=".2 .3 .8 1"/>
      <!-- Shows the heading; does not collide, so heading never changes what is touched. -->
      <geom name="agent_nose" type="box" pos=".05 0 0" size=".03 .01 .01" rgba=".9 .9 .2 1"/>
    </body>
  </worldbody>

  <actuator>
    <position name="drive_x" class="servo" joint="root_x"/>
    <position name="drive_y" class="servo" joint="root_y"/>
    <position name="drive_yaw" class="servo" joint="root_yaw"/>
  </actuator>
</mujoco>
