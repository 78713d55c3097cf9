<!-- Grasp (a): the parallel gripper (gripper.xml) pinches the centre of a pre-tensioned drum from both sides and
     closes fully; the drum stops the pads at its squeezed thickness. Run it with the implicit step at the robot's
     2 ms: `msmtn-mj run models/parallel_gripper/drum.xml --implicit`. See README.md. -->
<mujoco model="parallel_gripper_drum">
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
    <!-- The drum: a rubber disk of radius 35 mm, 20 kPa pre-tension, its rim fixed to a hoop on a post, lying in
         the jaws' mid-plane (z = 0.1) with its centre between the pads. -->
    <body name="drum_frame" pos="0 0 0.1">
      <geom type="cylinder" size="0.004 0.05" pos="0.045 0 -0.05" rgba="0.5 0.5 0.55 1" contype="0" conaffinity="0"/>
      <geom type="box" size="0.004 0.004 0.002" pos="0.039 0 -0.002" rgba="0.5 0.5 0.55 1" contype="0" conaffinity="0"/>
      <!-- assets/drum.obj: Mesh.disk(0.035, 0.005), vertex 0 at the centre (assets/make_meshes.py). Flex radius:
           half the membrane's thickness, so two pads squeezing it stop 0.5 mm apart. -->
      <flexcomp name="drum" type="mesh" file="assets/drum.obj" dim="2" radius="0.00025" rgba="0.2 0.6 0.3 1">
        <contact selfcollide="none"/>
      </flexcomp>
    </body>
  </worldbody>

  <custom>
    <text name="msmtn:drum"
          data="model=msmtn young=1000000 poisson=0.45 thickness=0.0005 density=1100 fixed=boundary prestress=20000
                damping_mass=20 contact_solimp=0.99,0.9999,0.000025,0.5,2"/>
    <!-- close from 30 mm open to fully closed over 0.3 s, then hold -->
    <text name="msmtn-run" data="steps=1000 table=11 ctrl:grip=ramp(0,0.025,0.05,0.35)"/>
  </custom>
</mujoco>
