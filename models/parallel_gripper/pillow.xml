<!-- Grasp (c): the parallel gripper (gripper.xml) squeezes an inflated pillow, a closed membrane under pressure,
     to half its thickness. It rests on the open lower pad; the example keeps the enclosed gas isothermal
     (pressure = p0 V0 / V, set on the membrane handle every step). Run it with the implicit step at the robot's
     2 ms: `msmtn-mj run models/parallel_gripper/pillow.xml --implicit` (at constant pressure). See README.md. -->
<mujoco model="parallel_gripper_pillow">
  <include file="gripper.xml"/>
  <!-- the robot's 2 ms; pyramidal friction cones (the implicit step holds pyramidal rows, elliptic friction lags) -->
  <option timestep="0.002" integrator="Euler" cone="pyramidal"/>

  <visual>
    <global azimuth="150" elevation="-20"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
  </visual>

  <worldbody>
    <light pos="0 0 1" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="0.3 0.3 0.05" rgba="0.3 0.35 0.4 1"/>
    <!-- The pillow: assets/pillow.obj, a closed lens of radius 35 mm and 20 mm thickness (assets/make_meshes.py),
         centred between the jaws, its bottom resting on the open lower pad (face at z = 0.085). Flex radius: half
         the membrane's thickness. -->
    <flexcomp name="pillow" type="mesh" file="assets/pillow.obj" dim="2" pos="0 0 0.09525" radius="0.00025"
              rgba="0.9 0.5 0.6 1">
      <contact selfcollide="none"/>
    </flexcomp>
  </worldbody>

  <custom>
    <text name="msmtn:pillow"
          data="model=msmtn young=1000000 poisson=0.45 thickness=0.0005 density=1100 pressure=300 damping_mass=20
                contact_solimp=0.99,0.9999,0.000025,0.5,2"/>
    <!-- settle 0.3 s at 300 Pa, then close each finger 8.6 mm over 0.5 s (the pads' gap from 30 to about 13.4 mm,
         half the pillow's thickness, less the servo's give) and hold -->
    <text name="msmtn-run" data="steps=1000 table=11 ctrl:grip=ramp(0,0.0086,0.3,0.8)"/>
  </custom>
</mujoco>
