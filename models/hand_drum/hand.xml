<!-- A three-finger hand, written as robot models are: its own compiler settings and default classes,
     including main-level joint and geom defaults (limits, armature, friction loss, contact softness) that
     would reach anything else added to the scene. msmtn_mj sets every physics attribute of the membrane
     it adds, so none of this changes the drum. Included by scene.xml. -->
<mujoco model="hand">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <joint limited="true" range="0.15 1.35" armature="0.1" frictionloss="0.05" damping="0.2"/>
    <geom contype="1" conaffinity="1" condim="3" friction="1 0.01 0.001" solref="0.01 1" rgba="0.8 0.8 0.82 1"/>
    <default class="hand">
      <geom rgba="0.25 0.25 0.3 1"/>
      <default class="knuckle">
        <!-- 0: finger horizontal, pointing out; positive: closing, the tip swinging down and in -->
        <joint type="hinge" range="0 1.45" armature="0.001" damping="0.02" frictionloss="0.001"/>
        <position kp="1" ctrlrange="0 1.45"/>
      </default>
      <default class="link">
        <geom type="capsule" size="0.006" mass="0.01" rgba="0.85 0.55 0.2 1"/>
      </default>
      <default class="tip">
        <geom type="sphere" size="0.008" mass="0.004" rgba="0.9 0.3 0.2 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <!-- The palm hangs 0.03 m above the drum's rest plane; each finger is a 0.06 m link from a knuckle
         0.03 m from the palm's centre. -->
    <body name="palm" pos="0 0 0.13" childclass="hand">
      <geom type="cylinder" size="0.04 0.008" mass="0.2" contype="0" conaffinity="0"/>
      <body name="finger1" pos="0.03 0 0">
        <joint name="knuckle1" class="knuckle" axis="0 1 0"/>
        <geom class="link" fromto="0 0 0 0.06 0 0"/>
        <geom name="tip1" class="tip" pos="0.06 0 0"/>
      </body>
      <body name="finger2" pos="-0.015 0.025981 0" euler="0 0 2.0943951">
        <joint name="knuckle2" class="knuckle" axis="0 1 0"/>
        <geom class="link" fromto="0 0 0 0.06 0 0"/>
        <geom name="tip2" class="tip" pos="0.06 0 0"/>
      </body>
      <body name="finger3" pos="-0.015 -0.025981 0" euler="0 0 -2.0943951">
        <joint name="knuckle3" class="knuckle" axis="0 1 0"/>
        <geom class="link" fromto="0 0 0 0.06 0 0"/>
        <geom name="tip3" class="tip" pos="0.06 0 0"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="close1" joint="knuckle1" class="knuckle"/>
    <position name="close2" joint="knuckle2" class="knuckle"/>
    <position name="close3" joint="knuckle3" class="knuckle"/>
  </actuator>
</mujoco>
