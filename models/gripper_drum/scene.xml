<!-- A robot finger on a vertical linear stage (position actuator) presses into a drum membrane held by a
     frame body; the run prints force against indentation. See README.md. -->
<mujoco model="gripper_drum">
  <compiler angle="degree"/>
  <!-- Euler is stable below about 0.45 ms on this mesh and material at rest; stretch stiffens it. -->
  <option timestep="0.0002" integrator="Euler"/>

  <visual>
    <global azimuth="140" elevation="-20"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.35 0.5 0.65" rgb2="0.05 0.05 0.1" width="512" height="3072"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.15 0.2" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>

  <default>
    <default class="frame">
      <geom type="box" rgba="0.5 0.5 0.55 1"/>
    </default>
    <default class="robot">
      <geom rgba="0.9 0.55 0.15 1" contype="0" conaffinity="0"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="0.6 0.6 0.05" material="grid"/>

    <!-- The drum: a 0.2 m square rubber sheet, edges clamped in a frame 0.1 m above the floor. -->
    <body name="drum_frame" pos="0 0 0.1">
      <geom class="frame" size="0.12 0.01 0.01" pos="0 0.11 0"/>
      <geom class="frame" size="0.12 0.01 0.01" pos="0 -0.11 0"/>
      <geom class="frame" size="0.01 0.1 0.01" pos="0.11 0 0"/>
      <geom class="frame" size="0.01 0.1 0.01" pos="-0.11 0 0"/>
      <geom class="frame" size="0.01 0.01 0.045" pos="0.11 0.11 -0.055"/>
      <geom class="frame" size="0.01 0.01 0.045" pos="-0.11 0.11 -0.055"/>
      <geom class="frame" size="0.01 0.01 0.045" pos="0.11 -0.11 -0.055"/>
      <geom class="frame" size="0.01 0.01 0.045" pos="-0.11 -0.11 -0.055"/>
      <!-- 9 x 9 points 0.025 m apart; vertex (ix, iy) is number 9 ix + iy, the centre 40. -->
      <flexcomp name="drum" type="grid" dim="2" count="9 9 1" spacing="0.025 0.025 1" radius="0.002"
                rgba="0.2 0.6 0.3 1">
        <!-- frictionless; the rest of the contact is the membrane default (msmtn_mj.scene.contact), made for light vertices -->
        <contact selfcollide="none" condim="1"/>
        <edge damping="1e-6"/>
      </flexcomp>
    </body>

    <!-- The robot: a column, a carriage on a vertical slide, an arm and a finger with a round tip. -->
    <geom class="robot" type="box" size="0.02 0.02 0.2" pos="-0.25 0 0.2" rgba="0.3 0.3 0.35 1"/>
    <body name="carriage" pos="-0.25 0 0.2">
      <joint name="lift" type="slide" axis="0 0 1" range="-0.1 0.1" damping="25"/>
      <geom class="robot" type="box" size="0.03 0.03 0.03" pos="0.05 0 0" mass="0.2"/>
      <geom class="robot" type="box" size="0.11 0.012 0.012" pos="0.18 0 0" mass="0.05"/>
      <body name="finger" pos="0.25 0 -0.02">
        <geom class="robot" type="capsule" fromto="0 0 0 0 0 -0.055" size="0.008" mass="0.02"/>
        <geom name="tip" type="sphere" pos="0 0 -0.063" size="0.012" mass="0.01" rgba="0.9 0.3 0.2 1"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- Position servo on the stage; ctrl is the stage offset (m). The tip starts 5 mm above the drum's rest plane. -->
    <position name="press" joint="lift" kp="2000" ctrlrange="-0.1 0.1"/>
  </actuator>

  <custom>
    <text name="msmtn:drum"
          data="model=msmtn young=1000000 poisson=0.45 thickness=0.0005 density=1000 fixed=boundary damping_mass=100"/>
    <text name="msmtn-run" data="steps=4000 table=9 ctrl:press=ramp(0,-0.035,0.05,0.65) indent:drum=tip"/>
  </custom>
</mujoco>
