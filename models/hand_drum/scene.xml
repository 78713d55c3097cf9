<!-- A three-finger hand (hand.xml, its own default classes) closes its fingers on a clamped rubber drum:
     the drum stops them. The run prints the knuckle angles and the drum's contact force. See README.md. -->
<mujoco model="hand_drum">
  <include file="hand.xml"/>
  <!-- Euler is stable below about 0.33 ms on this drum at rest (msmtn-mj run prints the estimate). -->
  <option timestep="0.0002" integrator="Euler"/>

  <visual>
    <global azimuth="120" elevation="-25"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
  </visual>

  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1"/>
    <!-- The drum: a 0.3 m square rubber sheet, edges clamped 0.1 m above the ground. -->
    <body name="drum_frame" pos="0 0 0.1">
      <!-- 13 x 13 points 0.025 m apart; vertex (ix, iy) is number 13 ix + iy, the centre 84. -->
      <flexcomp name="drum" type="grid" dim="2" count="13 13 1" spacing="0.025 0.025 1" radius="0.002"
                rgba="0.2 0.6 0.3 1">
        <edge equality="false"/>
      </flexcomp>
    </body>
  </worldbody>

  <custom>
    <text name="msmtn:drum"
          data="model=msmtn young=1000000 poisson=0.45 thickness=0.0005 density=1000 fixed=boundary damping_mass=60"/>
    <!-- close every finger to 1 rad (its tip 29 mm below the drum's rest plane) over 0.8 s, then hold -->
    <text name="msmtn-run"
          data="steps=10000 table=11 ctrl:close1=ramp(0,1.0,0.1,0.9) ctrl:close2=ramp(0,1.0,0.1,0.9) ctrl:close3=ramp(0,1.0,0.1,0.9)"/>
  </custom>
</mujoco>
