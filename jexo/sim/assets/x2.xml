<!--
  ExoMotus-X2-like exoskeleton and its wearer, sagittal plane (jexo.sim).

  One rigid segment per body carries the wearer's segment and the X2 link strapped to it:
  inertials are Winter's anthropometric table for the default subject (1.74 m, 70 kg) combined
  with the X2 link masses of CORC's x2_params.yaml (jexo/sim/anthropometry.py computes them;
  jexo/sim/x2_model.py rescales them per subject; a test checks that both agree).

  Sign convention (jexo.names): hip and knee flexion positive, trunk forward lean positive,
  x forward, z up. Hips rotate about -y (flexion swings the thigh forward), knees about +y,
  the pelvis pitch about +y (forward lean).

  Joints: a planar root (slide x, slide z, hinge pitch); exo hips and knees with the X2's
  limits, viscous friction (damping) and Coulomb friction (frictionloss); passive ankles with
  the wearer's ankle quasi-stiffness. Actuators (ctrl order): 4 exo torque motors (JOINTS
  order, +-100 Nm), 4 wearer joint torques, 3 harness forces on the root (see
  jexo/sim/human.py: body-weight support and a trolley that follows the treadmill belt).
  Contact: a heel and a toe sphere per foot against the floor plane and 6 terrain boxes
  (jexo/sim/terrain.py moves them; parked far below the floor for level walking).
-->
<mujoco model="x2_wearer">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="Euler" solver="Newton" iterations="4" ls_iterations="8"
          cone="pyramidal"/>
  <size memory="1M"/>

  <default>
    <geom contype="0" conaffinity="0" rgba="0.75 0.75 0.8 1"/>
    <default class="exo_joint">
      <joint type="hinge" armature="0.05"/>
    </default>
    <default class="foot_contact">
      <geom type="sphere" size="0.025" contype="1" conaffinity="0" condim="3" friction="1.0 0.005 0.0001"
            rgba="0.9 0.4 0.3 1"/>
    </default>
    <default class="terrain">
      <geom type="box" contype="0" conaffinity="1" condim="3" friction="1.0 0.005 0.0001" rgba="0.5 0.6 0.5 1"/>
    </default>
    <default class="sole">
      <site type="box" size="0.16 0.05 0.04" rgba="0.2 0.8 0.2 0.2"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 -3 3" dir="0 1 -1"/>
    <geom name="floor" type="plane" size="0 0 0.05" contype="0" conaffinity="1" condim="3"
          friction="1.0 0.005 0.0001" rgba="0.3 0.3 0.35 1"/>
    <geom name="terrain_0" class="terrain" pos="-50 0 -10" size="0.14 0.5 0.1"/>
    <geom name="terrain_1" class="terrain" pos="-51 0 -10" size="0.14 0.5 0.1"/>
    <geom name="terrain_2" class="terrain" pos="-52 0 -10" size="0.14 0.5 0.1"/>
    <geom name="terrain_3" class="terrain" pos="-53 0 -10" size="0.14 0.5 0.1"/>
    <geom name="terrain_4" class="terrain" pos="-54 0 -10" size="0.14 0.5 0.1"/>
    <geom name="terrain_5" class="terrain" pos="-55 0 -10" size="0.14 0.5 0.1"/>

    <body name="pelvis" pos="0 0 0.8579">
      <joint name="root_x" type="slide" axis="1 0 0" damping="0"/>
      <joint name="root_z" type="slide" axis="0 0 1" damping="0"/>
      <joint name="root_pitch" type="hinge" axis="0 1 0" damping="0"/>
      <inertial pos="-0.0303 0 0.297" mass="57.76" diaginertia="3.3685 3.3685 0.6737"/>
      <geom name="trunk" type="capsule" fromto="0 0 0.05 0 0 0.5" size="0.12"/>
      <geom name="head" type="sphere" pos="0 0 0.68" size="0.1"/>
      <geom name="backpack" type="box" pos="-0.17 0 0.22" size="0.06 0.15 0.175" rgba="0.2 0.3 0.6 1"/>
      <site name="imu" pos="-0.17 0 0.3" size="0.02"/>

      <body name="thigh_l" pos="0 0.1 0">
        <joint name="hip_l" class="exo_joint" axis="0 -1 0" range="-0.6981 2.0944" damping="5.01" frictionloss="4.58"/>
        <inertial pos="0 0 -0.1764" mass="9.84" diaginertia="0.14846 0.14846 0.02969"/>
        <geom name="thigh_l" type="capsule" fromto="0 0 0 0 0 -0.39" size="0.07"/>
        <body name="shank_l" pos="0 0 -0.39">
          <joint name="knee_l" class="exo_joint" axis="0 1 0" range="0 2.0944" damping="3.26" frictionloss="4.67"/>
          <inertial pos="0 0 -0.18" mass="4.365" diaginertia="0.06289 0.06289 0.01258"/>
          <geom name="shank_l" type="capsule" fromto="0 0 0 0 0 -0.40" size="0.05"/>
          <body name="foot_l" pos="0 0 -0.40">
            <joint name="ankle_l" type="hinge" axis="0 -1 0" range="-0.6 0.6" damping="3"/>
            <inertial pos="0.082 0 -0.0339" mass="2.265" diaginertia="0.02331 0.02331 0.00466"/>
            <geom name="heel_l" class="foot_contact" pos="-0.02525 0 -0.04286"/>
            <geom name="toe_l" class="foot_contact" pos="0.18923 0 -0.04286"/>
            <site name="sole_l" class="sole" pos="0.082 0 -0.06786"/>
          </body>
        </body>
      </body>

      <body name="thigh_r" pos="0 -0.1 0">
        <joint name="hip_r" class="exo_joint" axis="0 -1 0" range="-0.6981 2.0944" damping="4.30" frictionloss="3.25"/>
        <inertial pos="0 0 -0.1764" mass="9.84" diaginertia="0.14846 0.14846 0.02969"/>
        <geom name="thigh_r" type="capsule" fromto="0 0 0 0 0 -0.39" size="0.07"/>
        <body name="shank_r" pos="0 0 -0.39">
          <joint name="knee_r" class="exo_joint" axis="0 1 0" range="0 2.0944" damping="4.45" frictionloss="5.16"/>
          <inertial pos="0 0 -0.18" mass="4.365" diaginertia="0.06289 0.06289 0.01258"/>
          <geom name="shank_r" type="capsule" fromto="0 0 0 0 0 -0.40" size="0.05"/>
          <body name="foot_r" pos="0 0 -0.40">
            <joint name="ankle_r" type="hinge" axis="0 -1 0" range="-0.6 0.6" damping="3"/>
            <inertial pos="0.082 0 -0.0339" mass="2.265" diaginertia="0.02331 0.02331 0.00466"/>
            <geom name="heel_r" class="foot_contact" pos="-0.02525 0 -0.04286"/>
            <geom name="toe_r" class="foot_contact" pos="0.18923 0 -0.04286"/>
            <site name="sole_r" class="sole" pos="0.082 0 -0.06786"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="exo_hip_l" joint="hip_l" ctrlrange="-100 100"/>
    <motor name="exo_hip_r" joint="hip_r" ctrlrange="-100 100"/>
    <motor name="exo_knee_l" joint="knee_l" ctrlrange="-100 100"/>
    <motor name="exo_knee_r" joint="knee_r" ctrlrange="-100 100"/>
    <motor name="human_hip_l" joint="hip_l"/>
    <motor name="human_hip_r" joint="hip_r"/>
    <motor name="human_knee_l" joint="knee_l"/>
    <motor name="human_knee_r" joint="knee_r"/>
    <motor name="human_ankle_l" joint="ankle_l"/>
    <motor name="human_ankle_r" joint="ankle_r"/>
    <motor name="harness_x" joint="root_x"/>
    <motor name="harness_z" joint="root_z"/>
    <motor name="harness_pitch" joint="root_pitch"/>
  </actuator>

  <sensor>
    <jointpos name="hip_l" joint="hip_l"/>
    <jointpos name="hip_r" joint="hip_r"/>
    <jointpos name="knee_l" joint="knee_l"/>
    <jointpos name="knee_r" joint="knee_r"/>
    <jointvel name="dhip_l" joint="hip_l"/>
    <jointvel name="dhip_r" joint="hip_r"/>
    <jointvel name="dknee_l" joint="knee_l"/>
    <jointvel name="dknee_r" joint="knee_r"/>
    <framequat name="imu" objtype="site" objname="imu"/>
    <actuatorfrc name="tau_hip_l" actuator="exo_hip_l"/>
    <actuatorfrc name="tau_hip_r" actuator="exo_hip_r"/>
    <actuatorfrc name="tau_knee_l" actuator="exo_knee_l"/>
    <actuatorfrc name="tau_knee_r" actuator="exo_knee_r"/>
    <touch name="fsr_l" site="sole_l"/>
    <touch name="fsr_r" site="sole_r"/>
  </sensor>
</mujoco>
