<!-- A parallel-jaw gripper with flat pads, written in the style of commercial grippers (as in MuJoCo Menagerie's
     hand models): two fingers on slide joints coupled by a joint equality (they move together), a fixed tendon
     "split" that measures their mean closing travel, and ONE force-limited position actuator on that tendon. Its own
     default classes set joint armature, damping and limited ranges, and the pads' contact (box pads with
     friction). The gripper points along +x with its jaws closing along z (a side grasp): the pads' inner faces
     sit at z = 0.1 +- (0.015 - q) in the world, q the tendon length (each finger's closing travel; the gap
     between the pads is 30 mm - 2 q), over x in [-12, 12] mm and y in [-10, 10] mm. It starts open (q = 0).
     The base rides on a vertical slide "lift" (the arm's last axis) with a position servo. Every body is
     gravity-compensated (an arm holds it). Included by the scene files. -->
<mujoco model="parallel_gripper">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="parallel_gripper">
      <joint armature="0.01" damping="1" frictionloss="0.01"/>
      <geom contype="0" conaffinity="0" group="2" rgba="0.2 0.2 0.22 1"/>
      <default class="lift">
        <joint type="slide" axis="0 0 1" range="-0.05 0.15" armature="1" damping="100"/>
        <position kp="4000" ctrlrange="-0.05 0.15" forcerange="-200 200"/>
      </default>
      <default class="finger">
        <!-- q = 0: open (30 mm between the pads); q = 0.015: the pads touch -->
        <joint type="slide" range="0 0.015" armature="0.05" damping="5" frictionloss="0.01"/>
        <geom type="box" mass="0.05" rgba="0.75 0.75 0.78 1"/>
      </default>
      <default class="pad">
        <!-- pyramidal cone (scene option): the membrane's implicit step holds pyramidal contact rows -->
        <geom type="box" size="0.012 0.01 0.002" mass="0.005" contype="0" conaffinity="1" condim="3"
              friction="1.0 0.005 0.0001" solref="0.004 1" solimp="0.99 0.999 0.0001 0.5 2" group="3"
              rgba="0.15 0.15 0.15 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="gripper_base" pos="-0.1 0 0.1" childclass="parallel_gripper" gravcomp="1">
      <joint name="lift" class="lift"/>
      <geom name="palm" type="box" size="0.03 0.035 0.045" mass="0.6"/>
      <body name="finger_top" gravcomp="1">
        <joint name="finger_top" class="finger" axis="0 0 -1"/>
        <geom class="finger" pos="0.05 0 0.027" size="0.04 0.01 0.008"/>
        <geom class="finger" pos="0.1 0 0.027" size="0.012 0.01 0.008" mass="0.01"/>
        <geom name="pad_top" class="pad" pos="0.1 0 0.017"/>
      </body>
      <body name="finger_bottom" gravcomp="1">
        <joint name="finger_bottom" class="finger" axis="0 0 1"/>
        <geom class="finger" pos="0.05 0 -0.027" size="0.04 0.01 0.008"/>
        <geom class="finger" pos="0.1 0 -0.027" size="0.012 0.01 0.008" mass="0.01"/>
        <geom name="pad_bottom" class="pad" pos="0.1 0 -0.017"/>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="finger_top" body2="finger_bottom"/>
  </contact>

  <tendon>
    <!-- the mean closing travel of the two fingers: 15 mm less half the gap between the pads -->
    <fixed name="split" class="parallel_gripper">
      <joint joint="finger_top" coef="0.5"/>
      <joint joint="finger_bottom" coef="0.5"/>
    </fixed>
  </tendon>

  <equality>
    <joint joint1="finger_top" joint2="finger_bottom" polycoef="0 1 0 0 0" solref="0.005 1" solimp="0.95 0.99 0.001"/>
  </equality>

  <actuator>
    <!-- ctrl: the target closing travel (m); 0.025 is "fully closed", 10 mm past touching: the servo squeezes
         whatever it holds with its full force, limited to 20 N on the tendon (10 N per finger) -->
    <position name="grip" tendon="split" class="parallel_gripper" kp="2000" ctrlrange="0 0.025" forcerange="-20 20"/>
    <position name="lift" joint="lift" class="lift"/>
  </actuator>
</mujoco>
