<!--
  Harvester arm: 4 revolute DOF (base yaw, shoulder pitch, elbow pitch, wrist pitch) and a
  cut-and-hold clipper (two curved jaws with rubber pads on slide joints, coupled to one driven
  joint). The single model of the arm: MuJoCo (via the scene) and Pinocchio both load this file.
  Pinocchio reads only the first body tree under worldbody, so the arm must stay first and alone.

  Frame: base at the origin, z up, the arm points along +x at q = 0 (all links horizontal).
  Pitch joints turn about -y so that a positive angle raises the link.
  Numbers (see assets/arm/README.md): link lengths reach blooms 0.35..1.2 m high 0.3..0.9 m in front
  of the base; masses and torque limits of a small aluminium arm (UR5e-class torques, lighter links).
-->
<mujoco model="harvester_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <default>
    <default class="arm">
      <joint damping="2" armature="0.05" frictionloss="0.1"/>
      <geom contype="2" conaffinity="29" condim="3" friction="0.8 0.02 0.001" material="arm_grey"/>
      <position inheritrange="1"/>
      <default class="link">
        <geom type="capsule"/>
      </default>
      <default class="jaw">
        <!-- A weak spring centres the floating pair once it lets go (1 N at 20 mm off centre). -->
        <joint type="slide" axis="0 1 0" damping="5" armature="0.005" frictionloss="2" stiffness="50" springref="0.0175"/>
        <!-- Polished steel slides on plant tissue (friction ~0.3): a bloom knocked between the
             open jaws falls out instead of riding along wedged between them. -->
        <geom type="box" material="jaw_steel" mass="0.02" friction="0.3 0.005 0.0001" priority="1"/>
      </default>
      <default class="pad">
        <!-- Rubber pads: high friction, torsional friction (condim 4), stiff-but-soft contact.
             ../shared/STACK.md: friction 1.2, condim 4, solref 0.004 held a 29 g bloom over a 0.6 m carry. -->
        <geom type="box" material="pad_rubber" friction="1.2 0.02 0.001" condim="4"
              solref="0.004 1" solimp="0.95 0.99 0.001" priority="1" mass="0.005"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="arm_grey" rgba="0.72 0.74 0.78 1" specular="0.4" shininess="0.5"/>
    <material name="arm_dark" rgba="0.18 0.19 0.21 1" specular="0.3"/>
    <material name="arm_orange" rgba="0.95 0.45 0.08 1" specular="0.3"/>
    <material name="jaw_steel" rgba="0.55 0.57 0.6 1" specular="0.8" shininess="0.8"/>
    <material name="pad_rubber" rgba="0.08 0.08 0.08 1" specular="0.05"/>
  </asset>

  <worldbody>
    <body name="base" childclass="arm">
      <geom name="pedestal" type="cylinder" size="0.09 0.2" pos="0 0 0.2" material="arm_dark" mass="12"/>
      <body name="turret" pos="0 0 0.4" gravcomp="1">
        <!-- Base yaw: +-170 deg, like most small arms' base joints. -->
        <joint name="base_yaw" axis="0 0 1" range="-2.97 2.97" actuatorgravcomp="true"/>
        <geom name="turret" type="cylinder" size="0.075 0.04" pos="0 0 0.03" material="arm_orange" mass="1.5"/>
        <body name="upper_arm" pos="0 0 0.07" gravcomp="1">
          <joint name="shoulder_pitch" axis="0 -1 0" range="-0.6 2.2" actuatorgravcomp="true"/>
          <geom name="shoulder" type="cylinder" size="0.06 0.055" zaxis="0 1 0" material="arm_dark" mass="0.6"/>
          <geom name="upper_arm" class="link" fromto="0 0 0 0.55 0 0" size="0.04" mass="2.4"/>
          <body name="forearm" pos="0.55 0 0" gravcomp="1">
            <joint name="elbow_pitch" axis="0 -1 0" range="-2.7 2.7" actuatorgravcomp="true"/>
            <geom name="elbow" type="cylinder" size="0.048 0.045" zaxis="0 1 0" material="arm_dark" mass="0.4"/>
            <geom name="forearm" class="link" fromto="0 0 0 0.5 0 0" size="0.032" mass="1.5"/>
            <body name="wrist" pos="0.5 0 0" gravcomp="1">
              <joint name="wrist_pitch" axis="0 -1 0" range="-2.0 2.0" actuatorgravcomp="true"/>
              <geom name="wrist" type="cylinder" size="0.035 0.035" zaxis="0 1 0" material="arm_orange" mass="0.3"/>
              <geom name="wrist_link" class="link" fromto="0 0 0 0.085 0 0" size="0.025" mass="0.25"/>
              <!-- Clipper: a palm at x = 0.095, jaws from x = 0.10 to 0.17, cut point in the middle. -->
              <body name="clipper" pos="0.095 0 0" gravcomp="1">
                <geom name="palm" type="box" size="0.012 0.05 0.018" material="arm_dark" mass="0.12"/>
                <site name="cut_point" pos="0.07 0 0" size="0.004" rgba="1 0 0 0.6" group="4"/>
                <!-- Geom masses are explicit: Pinocchio ignores a mass set in a default class. -->
                <body name="jaw_left" pos="0 0 0" gravcomp="1">
                  <joint name="jaw_left" class="jaw" range="-0.035 0.035"/>
                  <!-- Curved jaw: three segments bowing outward, a rubber pad on the inner face. -->
                  <geom name="jaw_left_a" class="jaw" mass="0.02" size="0.018 0.003 0.012" pos="0.03 0.006 0" euler="0 0 0.25"/>
                  <geom name="jaw_left_b" class="jaw" mass="0.02" size="0.02 0.003 0.012" pos="0.067 0.01 0"/>
                  <geom name="jaw_left_c" class="jaw" mass="0.02" size="0.016 0.003 0.012" pos="0.1 0.006 0" euler="0 0 -0.35"/>
                  <geom name="pad_left" class="pad" mass="0.005" size="0.022 0.003 0.011" pos="0.07 0.004 0"/>
                </body>
                <body name="jaw_right" pos="0 0 0" gravcomp="1">
                  <joint name="jaw_right" class="jaw" axis="0 -1 0" range="-0.035 0.035"/>
                  <geom name="jaw_right_a" class="jaw" mass="0.02" size="0.018 0.003 0.012" pos="0.03 -0.006 0" euler="0 0 -0.25"/>
                  <geom name="jaw_right_b" class="jaw" mass="0.02" size="0.02 0.003 0.012" pos="0.067 -0.01 0"/>
                  <geom name="jaw_right_c" class="jaw" mass="0.02" size="0.016 0.003 0.012" pos="0.1 -0.006 0" euler="0 0 0.35"/>
                  <geom name="pad_right" class="pad" mass="0.005" size="0.022 0.003 0.011" pos="0.07 -0.004 0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- One driven mean half-gap, the difference free: an adaptive (self-centring) clipper. A
         stem off the clipper's centre line stops one jaw; the other closes on (each jaw may
         cross the centre line: the pair floats sideways, like jaws on a sliding carriage), so
         both rubber pads grip it with the same force, as a stem that bends into the jaws would. -->
    <fixed name="jaw_gap">
      <joint joint="jaw_left" coef="0.5"/>
      <joint joint="jaw_right" coef="0.5"/>
    </fixed>
  </tendon>

  <actuator>
    <!-- Position servos with force limits [N m]; gains give sub-mm steady state with gravity
         compensation routed through the actuators (actuatorgravcomp). -->
    <position name="base_yaw" joint="base_yaw" class="arm" kp="3000" kv="120" forcerange="-80 80"/>
    <position name="shoulder_pitch" joint="shoulder_pitch" class="arm" kp="6000" kv="250" forcerange="-150 150"/>
    <position name="elbow_pitch" joint="elbow_pitch" class="arm" kp="3000" kv="100" forcerange="-80 80"/>
    <position name="wrist_pitch" joint="wrist_pitch" class="arm" kp="600" kv="15" forcerange="-25 25"/>
    <!-- Clipper: mean half-gap [m], 0 = closed; each jaw squeezes with at most 8 N (the tendon
         force splits over its two joints; STACK: 6 N held a 29 g bloom). -->
    <position name="clipper" tendon="jaw_gap" class="arm" kp="6000" kv="40" ctrlrange="-0.005 0.035" forcerange="-16 16" inheritrange="0"/>
  </actuator>

  <sensor>
    <!-- The clipper's encoder: the mean half-gap between the jaws [m]. Jaws that shut on nothing
         read below zero (the pads meet), a stem between them reads about its radius. -->
    <tendonpos name="jaw_gap" tendon="jaw_gap"/>
    <!-- Each jaw's encoder [m]: where each pad stopped, so which side a second stem is on. -->
    <jointpos name="jaw_left" joint="jaw_left"/>
    <jointpos name="jaw_right" joint="jaw_right"/>
  </sensor>

  <keyframe>
    <!-- Home: folded back above the pedestal, out of the cameras' view of the plant, jaws open. -->
    <key name="home" qpos="-1.4 1.9 -2.5 -0.9 0.035 0.035" ctrl="-1.4 1.9 -2.5 -0.9 0.035"/>
  </keyframe>
</mujoco>
