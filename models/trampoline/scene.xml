<!-- A ball dropped on a trampoline: a 1 m square membrane, edges fixed to a frame, contact on. See README.md. -->
<mujoco model="trampoline">
  <compiler angle="degree"/>
  <option timestep="0.0004" integrator="Euler"/>

  <visual>
    <global azimuth="120" elevation="-20"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.35 0.5 0.65" rgb2="0.05 0.05 0.1" width="512" height="3072"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.15 0.2" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="4 4"/>
  </asset>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="1.5 1.5 0.1" material="grid"/>
    <body name="frame" pos="0 0 0.5">
      <geom type="box" size="0.54 0.04 0.02" pos="0 0.54 0" rgba="0.5 0.5 0.5 1"/>
      <geom type="box" size="0.54 0.04 0.02" pos="0 -0.54 0" rgba="0.5 0.5 0.5 1"/>
      <geom type="box" size="0.04 0.5 0.02" pos="0.54 0 0" rgba="0.5 0.5 0.5 1"/>
      <geom type="box" size="0.04 0.5 0.02" pos="-0.54 0 0" rgba="0.5 0.5 0.5 1"/>
      <geom type="cylinder" size="0.02 0.25" pos="0.54 0.54 -0.25" rgba="0.5 0.5 0.5 1"/>
      <geom type="cylinder" size="0.02 0.25" pos="-0.54 0.54 -0.25" rgba="0.5 0.5 0.5 1"/>
      <geom type="cylinder" size="0.02 0.25" pos="0.54 -0.54 -0.25" rgba="0.5 0.5 0.5 1"/>
      <geom type="cylinder" size="0.02 0.25" pos="-0.54 -0.54 -0.25" rgba="0.5 0.5 0.5 1"/>
      <!-- 9 x 9 points 0.125 m apart (exact in binary); vertex (ix, iy) is number 9 ix + iy, the centre 40. -->
      <flexcomp name="bed" type="grid" dim="2" count="9 9 1" spacing="0.125 0.125 1" radius="0.005"
                rgba="0.85 0.45 0.2 1">
        <contact selfcollide="none" condim="1"/>
        <edge damping="1e-5"/>
      </flexcomp>
    </body>
    <body name="ball" pos="0 0 0.9">
      <freejoint/>
      <geom type="sphere" size="0.15" mass="0.02" rgba="0.9 0.9 0.2 1"/>
    </body>
  </worldbody>

  <custom>
    <text name="msmtn:bed"
          data="model=msmtn young=80000 poisson=0.4 thickness=0.001 density=10 fixed=boundary damping_mass=150
                contact_solref=0.02,1 contact_solimp=0.9,0.95,0.001,0.5,2"/>
    <text name="msmtn-run" data="steps=5000 table=11"/>
  </custom>
</mujoco>
