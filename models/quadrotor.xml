<!--
  qsim quadrotor: the vehicle of the paper (Table 2) with four spinning rotor bodies.

  Frames and numbering (docs/equations.md §2.1): z up; x_B points to rotor 1, y_B to rotor 4.
  Rotor 1 at (+l, 0, 0), 2 at (0, -l, 0), 3 at (-l, 0, 0), 4 at (0, +l, 0), l = 0.23 m (Table 2).
  Rotors 1 and 3 spin counter-clockwise seen from above, 2 and 4 clockwise (s = +1, -1, +1, -1).
  Each rotor hinge axis points along the rotor's spin, so joint velocity = speed magnitude Omega_i >= 0.

  Mass properties: the whole vehicle (frame + 4 rotors) has m = 1.4 kg and
  I = diag(0.0132, 0.0132, 0.0233) kg m^2 about its CoG (Table 2). The split between frame and rotors
  is a modelling choice (rotor mass 0.03 kg and transverse inertia 3e-5 kg m^2 are not in the paper):
    frame mass = 1.4 - 4*0.03 = 1.28 kg
    frame Ix = Iy = 0.0132 - 4*3e-5 - 2*0.03*0.23^2 = 0.009906 kg m^2
    frame Iz = 0.0233 - 4*5.626e-5 - 4*0.03*0.23^2 = 0.01672696 kg m^2
  Rotor spin inertia I_r = 5.626e-5 kg m^2 (Table 2).
  qsim.MujocoPlant rewrites these values from its QuadParams at load time; a test checks that this
  file, as written, matches the Table 2 defaults.

  Forces: MuJoCo applies none of the aerodynamics by itself. MujocoPlant sets, every physics step,
  thrust b*Omega^2 and propeller drag torque d*Omega^2 on each rotor body, the motor torque between
  frame and rotor through the actuators below, and linear body drag. The gyroscopic effect comes from
  MuJoCo's own dynamics of the spinning rotor bodies.

  This file holds only the vehicle (free space, no floor); scene.xml adds floor and light.
-->
<mujoco model="qsim_quadrotor">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>

  <!-- Physics step 1 ms (docs/equations.md §0.5); gravity g = 9.81 m/s^2 along -z (Table 2 / §2.1). -->
  <option timestep="0.001" gravity="0 0 -9.81" integrator="Euler" density="0" viscosity="0"/>

  <default>
    <default class="quad">
      <joint damping="0" armature="0" frictionloss="0"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0"/>
        <default class="rotor_ccw">
          <geom type="cylinder" size="0.1 0.004" rgba="0.15 0.55 0.95 0.6"/>
        </default>
        <default class="rotor_cw">
          <geom type="cylinder" size="0.1 0.004" rgba="0.95 0.45 0.15 0.6"/>
        </default>
      </default>
      <default class="collision">
        <geom contype="1" conaffinity="1" group="3" density="0"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="frame" pos="0 0 0" childclass="quad">
      <freejoint name="root"/>
      <!-- Frame without rotors; see the header for how these numbers follow from Table 2. -->
      <inertial pos="0 0 0" mass="1.28" diaginertia="0.009906 0.009906 0.01672696"/>
      <geom name="hub" class="visual" type="box" size="0.05 0.05 0.02" rgba="0.2 0.2 0.2 1"/>
      <geom name="arm_x" class="visual" type="box" size="0.23 0.012 0.008" rgba="0.3 0.3 0.3 1"/>
      <geom name="arm_y" class="visual" type="box" size="0.012 0.23 0.008" rgba="0.3 0.3 0.3 1"/>
      <geom name="frame_collision" class="collision" type="box" size="0.3 0.3 0.03"/>
      <!-- IMU: lever arm p_s = (0.02, -0.01, 0.03) m and misalignment A_s = Rz(2 deg) Ry(0.5 deg) Rx(1 deg)
           (docs/equations.md §0.7); quat (w x y z) of A_s. -->
      <site name="imu" pos="0.02 -0.01 0.03" quat="0.99980077 0.00864898 0.00451478 0.01741351" size="0.01"/>

      <!-- Rotor 1, front (+x), CCW. -->
      <body name="rotor1" pos="0.23 0 0">
        <joint name="rotor1" type="hinge" axis="0 0 1"/>
        <inertial pos="0 0 0" mass="0.03" diaginertia="3e-5 3e-5 5.626e-5"/>
        <geom name="rotor1" class="rotor_ccw"/>
        <site name="rotor1" size="0.005"/>
      </body>
      <!-- Rotor 2, right (-y), CW. -->
      <body name="rotor2" pos="0 -0.23 0">
        <joint name="rotor2" type="hinge" axis="0 0 -1"/>
        <inertial pos="0 0 0" mass="0.03" diaginertia="3e-5 3e-5 5.626e-5"/>
        <geom name="rotor2" class="rotor_cw"/>
        <site name="rotor2" size="0.005"/>
      </body>
      <!-- Rotor 3, rear (-x), CCW. -->
      <body name="rotor3" pos="-0.23 0 0">
        <joint name="rotor3" type="hinge" axis="0 0 1"/>
        <inertial pos="0 0 0" mass="0.03" diaginertia="3e-5 3e-5 5.626e-5"/>
        <geom name="rotor3" class="rotor_ccw"/>
        <site name="rotor3" size="0.005"/>
      </body>
      <!-- Rotor 4, left (+y), CW. -->
      <body name="rotor4" pos="0 0.23 0">
        <joint name="rotor4" type="hinge" axis="0 0 -1"/>
        <inertial pos="0 0 0" mass="0.03" diaginertia="3e-5 3e-5 5.626e-5"/>
        <geom name="rotor4" class="rotor_cw"/>
        <site name="rotor4" size="0.005"/>
      </body>
    </body>
  </worldbody>

  <!-- Motor torque between frame and rotor i [N m]; MujocoPlant sets
       ctrl_i = I_r (k_u u_i - k_O0 - k_O1 Omega_i - k_O2 Omega_i^2) + d Omega_i^2 (docs/equations.md §0.3). -->
  <actuator>
    <motor name="motor1" joint="rotor1" gear="1"/>
    <motor name="motor2" joint="rotor2" gear="1"/>
    <motor name="motor3" joint="rotor3" gear="1"/>
    <motor name="motor4" joint="rotor4" gear="1"/>
  </actuator>

  <sensor>
    <gyro name="gyro" site="imu"/>
    <accelerometer name="accelerometer" site="imu"/>
    <framequat name="frame_quat" objtype="body" objname="frame"/>
    <framepos name="frame_pos" objtype="body" objname="frame"/>
    <framelinvel name="frame_linvel" objtype="body" objname="frame"/>
    <jointvel name="rotor1_speed" joint="rotor1"/>
    <jointvel name="rotor2_speed" joint="rotor2"/>
    <jointvel name="rotor3_speed" joint="rotor3"/>
    <jointvel name="rotor4_speed" joint="rotor4"/>
  </sensor>

  <!-- Hover at the origin for the paper set: Omega_h = sqrt(m g / 4 b) = 441.81 rad/s,
       motor torque at equilibrium = d Omega_h^2 = 0.34335 N m. -->
  <keyframe>
    <key name="hover" qpos="0 0 0 1 0 0 0 0 0 0 0" qvel="0 0 0 0 0 0 441.8100657 441.8100657 441.8100657 441.8100657"
         ctrl="0.34335 0.34335 0.34335 0.34335"/>
  </keyframe>
</mujoco>
