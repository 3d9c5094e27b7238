<!--
  humanoid-pose's own humanoid: about 1.70 m tall, about 71 kg, free-floating root.

  Frame: at identity root orientation the body faces +x, its left is +y, z is up.
  In the neutral stance (every joint at 0) the soles are flat at z = 0 when the
  root (pelvis) is at z = 0.95.

  Segment lengths and masses follow the anthropometric tables of D. A. Winter,
  "Biomechanics and Motor Control of Human Movement" (4th ed., 2009, Table 4.1,
  after Drillis & Contini 1966 and Dempster 1955), scaled to H = 1.70 m, M = 71 kg.

  Joint sign conventions (positive direction), chosen so that a left/right mirror
  maps a left joint's angle to the same angle of the right joint:
    *_x on a limb: abduction (leg/arm away from the midline); ankle_x: inversion.
    *_y on hip/shoulder/elbow/ankle: flexion (limb forward / ankle dorsiflexion);
    knee: flexion (shank backward).
    *_z on a limb: external rotation.
    abdomen_y, neck_y: forward flexion; abdomen_x, neck_x: bend to the body's left;
    abdomen_z: turn the chest to the body's left.
  Mirrored axes: a right joint's axis is (-ax, ay, -az) of its left counterpart.

  Keypoint sites are named exactly as humanoid_pose.skeleton.KEYPOINTS. "neck" is
  the midpoint of the shoulder joints and "head" the centre of the head (the ear
  midpoint), the same rules the 2D estimator uses for BlazePose landmarks.

  Geoms do not collide with each other (contype 2, conaffinity 1), only with the
  floor (contype 1, conaffinity 1): postures such as tree pose put a foot on the
  other thigh, and the IK keeps limbs apart through the keypoint targets.
-->
<mujoco model="humanoid">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" iterations="50" ls_iterations="20"/>
  <statistic center="0 0 0.9" extent="2"/>

  <asset>
    <material name="skin" rgba="0.87 0.68 0.55 1" specular="0.1"/>
    <material name="hair" rgba="0.22 0.14 0.09 1" specular="0.05"/>
    <material name="eye" rgba="0.08 0.06 0.05 1"/>
    <material name="lips" rgba="0.7 0.38 0.35 1"/>
    <material name="shirt" rgba="0.16 0.38 0.72 1" specular="0.05"/>
    <material name="trousers" rgba="0.18 0.18 0.24 1" specular="0.05"/>
    <material name="shoe" rgba="0.92 0.92 0.9 1" specular="0.2"/>
  </asset>

  <default>
    <default class="humanoid">
      <joint type="hinge" damping="1" armature="0.05" limited="true"/>
      <geom contype="2" conaffinity="1" condim="3" friction="1.0 0.005 0.0001"
            solref="0.005 1" solimp="0.95 0.99 0.001"/>
      <site type="sphere" size="0.012" rgba="1 0.1 0.1 1" group="4"/>
      <position inheritrange="1"/>
      <default class="sole">
        <geom type="box" friction="1.2 0.01 0.0002" material="shoe"/>
      </default>
      <default class="face">
        <geom contype="0" conaffinity="0" mass="0.001" group="1"/>
      </default>
      <!-- Position servos. kp [N m/rad] scales with the load a joint carries;
           it must exceed the gravitational stiffness m g h (about 700 N m/rad for
           the whole body over one ankle) several times, or a static pose sags
           and topples. forcerange [N m] is near the peak isometric torque of an
           adult (Anderson et al., J Biomech 2007; NASA-STD-3000 Vol. I, 4.9.3).
           Armature (reflected rotor inertia) keeps stiff servos on light
           segments stable at the 2 ms timestep. -->
      <default class="act_spine">
        <position kp="2500" kv="100" forcerange="-400 400"/>
      </default>
      <default class="act_neck">
        <position kp="200" kv="8" forcerange="-50 50"/>
      </default>
      <default class="act_shoulder">
        <position kp="400" kv="20" forcerange="-120 120"/>
      </default>
      <default class="act_elbow">
        <position kp="150" kv="8" forcerange="-80 80"/>
      </default>
      <default class="act_hip">
        <position kp="3000" kv="120" forcerange="-500 500"/>
      </default>
      <default class="act_knee">
        <position kp="3000" kv="120" forcerange="-500 500"/>
      </default>
      <default class="act_ankle">
        <position kp="3000" kv="100" forcerange="-350 350"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="pelvis" pos="0 0 0.95" childclass="humanoid">
      <freejoint name="root"/>
      <camera name="track" mode="trackcom" pos="3.6 0 0.1" xyaxes="0 1 0 -0.05 0 1" fovy="45"/>
      <camera name="side" mode="trackcom" pos="0 -3.6 0.1" xyaxes="1 0 0 0 0.05 1" fovy="45"/>
      <geom name="pelvis" type="capsule" fromto="0 -0.07 -0.02 0 0.07 -0.02" size="0.1"
            material="trousers" mass="10"/>

      <body name="torso" pos="0 0 0.1">
        <!-- Thoracolumbar spine: flexion 80, extension 25, lateral flexion 35,
             rotation 45 [deg] (AAOS, "Joint Motion: Method of Measuring and
             Recording", 1965; Kapandji, The Physiology of the Joints, vol. 3). -->
        <joint name="abdomen_y" axis="0 1 0" range="-25 80"/>
        <joint name="abdomen_x" axis="-1 0 0" range="-35 35"/>
        <joint name="abdomen_z" axis="0 0 1" range="-45 45"/>
        <geom name="abdomen" type="capsule" fromto="0 -0.06 0.07 0 0.06 0.07" size="0.095"
              material="shirt" mass="10"/>
        <geom name="chest" type="capsule" fromto="0 -0.08 0.25 0 0.08 0.25" size="0.11"
              material="shirt" mass="15"/>
        <site name="neck" pos="0 0 0.34"/>

        <body name="head" pos="0 0 0.4">
          <!-- Cervical spine: flexion 45, extension 45, lateral flexion 45 [deg] (AAOS). -->
          <joint name="neck_y" axis="0 1 0" range="-45 45"/>
          <joint name="neck_x" axis="-1 0 0" range="-45 45"/>
          <geom name="neck" type="capsule" fromto="0 0 -0.06 0 0 0.07" size="0.05"
                material="skin" mass="1"/>
          <geom name="head" type="sphere" pos="0 0 0.15" size="0.095" material="skin" mass="5"/>
          <geom name="hair" class="face" type="sphere" pos="-0.012 0 0.168" size="0.092"
                material="hair"/>
          <geom name="left_eye" class="face" type="sphere" pos="0.086 0.032 0.165" size="0.012"
                material="eye"/>
          <geom name="right_eye" class="face" type="sphere" pos="0.086 -0.032 0.165" size="0.012"
                material="eye"/>
          <geom name="nose" class="face" type="capsule" fromto="0.09 0 0.16 0.105 0 0.135"
                size="0.012" material="skin"/>
          <geom name="mouth" class="face" type="capsule" fromto="0.085 -0.02 0.105 0.085 0.02 0.105"
                size="0.007" material="lips"/>
          <geom name="left_ear" class="face" type="ellipsoid" pos="0 0.093 0.15"
                size="0.015 0.008 0.025" material="skin"/>
          <geom name="right_ear" class="face" type="ellipsoid" pos="0 -0.093 0.15"
                size="0.015 0.008 0.025" material="skin"/>
          <site name="head" pos="0 0 0.15"/>
        </body>

        <!-- Shoulder (glenohumeral + shoulder girdle): abduction 180, adduction 30,
             flexion 180, extension 60, internal rotation 70, external rotation 90
             [deg] (AAOS 1965; NASA-STD-3000 Vol. I, Fig. 3.3.4.1-1). -->
        <body name="left_upper_arm" pos="0 0.18 0.34">
          <joint name="left_shoulder_x" axis="1 0 0" range="-30 180"/>
          <joint name="left_shoulder_y" axis="0 -1 0" range="-60 180"/>
          <joint name="left_shoulder_z" axis="0 0 1" range="-70 90"/>
          <geom name="left_upper_arm" type="capsule" fromto="0 0 0 0 0 -0.27" size="0.045"
                material="shirt" mass="2"/>
          <site name="left_shoulder" pos="0 0 0"/>
          <body name="left_lower_arm" pos="0 0 -0.3">
            <!-- Elbow: flexion 150, hyperextension 5 [deg] (AAOS). -->
            <joint name="left_elbow" axis="0 -1 0" range="-5 150"/>
            <geom name="left_lower_arm" type="capsule" fromto="0 0 0 0 0 -0.22" size="0.037"
                  material="skin" mass="1.2"/>
            <geom name="left_hand" type="capsule" fromto="0 0 -0.27 0 0 -0.32" size="0.04"
                  material="skin" mass="0.5"/>
            <site name="left_elbow" pos="0 0 0"/>
            <site name="left_wrist" pos="0 0 -0.25"/>
          </body>
        </body>
        <body name="right_upper_arm" pos="0 -0.18 0.34">
          <joint name="right_shoulder_x" axis="-1 0 0" range="-30 180"/>
          <joint name="right_shoulder_y" axis="0 -1 0" range="-60 180"/>
          <joint name="right_shoulder_z" axis="0 0 -1" range="-70 90"/>
          <geom name="right_upper_arm" type="capsule" fromto="0 0 0 0 0 -0.27" size="0.045"
                material="shirt" mass="2"/>
          <site name="right_shoulder" pos="0 0 0"/>
          <body name="right_lower_arm" pos="0 0 -0.3">
            <joint name="right_elbow" axis="0 -1 0" range="-5 150"/>
            <geom name="right_lower_arm" type="capsule" fromto="0 0 0 0 0 -0.22" size="0.037"
                  material="skin" mass="1.2"/>
            <geom name="right_hand" type="capsule" fromto="0 0 -0.27 0 0 -0.32" size="0.04"
                  material="skin" mass="0.5"/>
            <site name="right_elbow" pos="0 0 0"/>
            <site name="right_wrist" pos="0 0 -0.25"/>
          </body>
        </body>
      </body>

      <!-- Hip: flexion 120, extension 30, abduction 45, adduction 30, internal and
           external rotation 45 [deg] (AAOS 1965; Kapandji vol. 2). -->
      <body name="left_thigh" pos="0 0.09 -0.045">
        <joint name="left_hip_x" axis="1 0 0" range="-30 45"/>
        <joint name="left_hip_y" axis="0 -1 0" range="-30 120"/>
        <joint name="left_hip_z" axis="0 0 1" range="-45 45"/>
        <geom name="left_thigh" type="capsule" fromto="0 0 -0.02 0 0 -0.39" size="0.068"
              material="trousers" mass="7"/>
        <site name="left_hip" pos="0 0 0"/>
        <body name="left_shin" pos="0 0 -0.42">
          <!-- Knee: active flexion 140, hyperextension 5 [deg] (Kapandji vol. 2). -->
          <joint name="left_knee" axis="0 1 0" range="-5 140"/>
          <geom name="left_shin" type="capsule" fromto="0 0 -0.02 0 0 -0.36" size="0.05"
                material="trousers" mass="3.3"/>
          <site name="left_knee" pos="0 0 0"/>
          <body name="left_foot" pos="0 0 -0.41">
            <!-- Ankle: dorsiflexion 30, plantar flexion 50 [deg] (Kapandji vol. 2);
                 subtalar inversion 35, eversion 15 [deg] (AAOS). -->
            <joint name="left_ankle_y" axis="0 -1 0" range="-50 30"/>
            <joint name="left_ankle_x" axis="-1 0 0" range="-15 35"/>
            <geom name="left_sole" class="sole" pos="0.06 0 -0.0375" size="0.125 0.048 0.0375"
                  mass="1"/>
            <site name="left_ankle" pos="0 0 0"/>
          </body>
        </body>
      </body>
      <body name="right_thigh" pos="0 -0.09 -0.045">
        <joint name="right_hip_x" axis="-1 0 0" range="-30 45"/>
        <joint name="right_hip_y" axis="0 -1 0" range="-30 120"/>
        <joint name="right_hip_z" axis="0 0 -1" range="-45 45"/>
        <geom name="right_thigh" type="capsule" fromto="0 0 -0.02 0 0 -0.39" size="0.068"
              material="trousers" mass="7"/>
        <site name="right_hip" pos="0 0 0"/>
        <body name="right_shin" pos="0 0 -0.42">
          <joint name="right_knee" axis="0 1 0" range="-5 140"/>
          <geom name="right_shin" type="capsule" fromto="0 0 -0.02 0 0 -0.36" size="0.05"
                material="trousers" mass="3.3"/>
          <site name="right_knee" pos="0 0 0"/>
          <body name="right_foot" pos="0 0 -0.41">
            <joint name="right_ankle_y" axis="0 -1 0" range="-50 30"/>
            <joint name="right_ankle_x" axis="1 0 0" range="-15 35"/>
            <geom name="right_sole" class="sole" pos="0.06 0 -0.0375" size="0.125 0.048 0.0375"
                  mass="1"/>
            <site name="right_ankle" pos="0 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="abdomen_y" joint="abdomen_y" class="act_spine"/>
    <position name="abdomen_x" joint="abdomen_x" class="act_spine"/>
    <position name="abdomen_z" joint="abdomen_z" class="act_spine"/>
    <position name="neck_y" joint="neck_y" class="act_neck"/>
    <position name="neck_x" joint="neck_x" class="act_neck"/>
    <position name="left_shoulder_x" joint="left_shoulder_x" class="act_shoulder"/>
    <position name="left_shoulder_y" joint="left_shoulder_y" class="act_shoulder"/>
    <position name="left_shoulder_z" joint="left_shoulder_z" class="act_shoulder"/>
    <position name="left_elbow" joint="left_elbow" class="act_elbow"/>
    <position name="right_shoulder_x" joint="right_shoulder_x" class="act_shoulder"/>
    <position name="right_shoulder_y" joint="right_shoulder_y" class="act_shoulder"/>
    <position name="right_shoulder_z" joint="right_shoulder_z" class="act_shoulder"/>
    <position name="right_elbow" joint="right_elbow" class="act_elbow"/>
    <position name="left_hip_x" joint="left_hip_x" class="act_hip"/>
    <position name="left_hip_y" joint="left_hip_y" class="act_hip"/>
    <position name="left_hip_z" joint="left_hip_z" class="act_hip"/>
    <position name="left_knee" joint="left_knee" class="act_knee"/>
    <position name="left_ankle_y" joint="left_ankle_y" class="act_ankle"/>
    <position name="left_ankle_x" joint="left_ankle_x" class="act_ankle"/>
    <position name="right_hip_x" joint="right_hip_x" class="act_hip"/>
    <position name="right_hip_y" joint="right_hip_y" class="act_hip"/>
    <position name="right_hip_z" joint="right_hip_z" class="act_hip"/>
    <position name="right_knee" joint="right_knee" class="act_knee"/>
    <position name="right_ankle_y" joint="right_ankle_y" class="act_ankle"/>
    <position name="right_ankle_x" joint="right_ankle_x" class="act_ankle"/>
  </actuator>
</mujoco>
