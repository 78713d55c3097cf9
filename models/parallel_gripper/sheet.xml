<!-- Grasp (b): the parallel gripper (gripper.xml) pinches the edge of a free sheet lying on a table, where it
     overhangs the table's edge over the lower pad, and lifts it 10 cm; friction holds it for 2 s. Run it with the
     implicit step at the robot's 2 ms: `msmtn-mj run models/parallel_gripper/sheet.xml --implicit`. See README.md. -->
<mujoco model="parallel_gripper_sheet">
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
    <!-- The table: its top at z = 0.085, level with the open lower pad's face; its edge at x = 16 mm, 4 mm past
         the pads' tips. -->
    <geom name="table" type="box" size="0.092 0.1 0.0425" pos="0.108 0 0.0425" rgba="0.55 0.45 0.35 1"
          contype="1" conaffinity="1"/>
    <!-- The sheet: 10 cm square, 17 x 17 points 6.25 mm apart, no fixed vertex; it lies on the table and, over its
         first 16 mm, on the lower pad (x from -16 to 84 mm). Flex radius: half its thickness. -->
    <flexcomp name="sheet" type="grid" dim="2" count="17 17 1" spacing="0.00625 0.00625 1" pos="0.034 0 0.08515"
              radius="0.00015" rgba="0.3 0.5 0.9 1">
      <contact selfcollide="none"/>
    </flexcomp>
  </worldbody>

  <custom>
    <text name="msmtn:sheet"
          data="model=msmtn young=1000000 poisson=0.45 thickness=0.0003 density=1100 damping_mass=20
                contact_solimp=0.99,0.9999,0.000015,0.5,2"/>
    <!-- close fully over 0.2 s, lift 10 cm over 0.5 s from 0.4 s, then hold 2 s -->
    <text name="msmtn-run"
          data="steps=1450 table=11 ctrl:grip=ramp(0,0.025,0.05,0.25) ctrl:lift=ramp(0,0.1,0.4,0.9)"/>
  </custom>
</mujoco>
