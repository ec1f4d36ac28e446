<!--
  lasship-2dof: the benchmark rig of hydrocascade (docs/rig.md).

  A planar two-link arm in the vertical x-z plane, gravity -z. Both hinges turn
  about -y, so that at angle q a link points along (cos q, 0, sin q) and a
  positive angle lifts it. Each hydraulic cylinder is a spatial tendon between
  two named pivot sites; its length limits are the cylinder's end stops
  (pin-to-pin length l = l_min + y, stroke y in [0, 0.2] m) and a motor on it
  carries the load force f_L = f_H - f_f that hydrocascade computes every step
  (gear 1: ctrl is the force in N, positive extends). MuJoCo then supplies
  y (actuator_length - l_min), dy/dt (actuator_velocity) and the moment arm
  J-bar = dy/dq (actuator_moment).

  SI units throughout: m, kg, s, rad, N. hydrocascade.model edits masses,
  lengths, pivots and end stops from the configuration with mjSpec, and locks
  the elbow (removes its joint) for the paper's experiment; the values below
  are the defaults of docs/rig.md.
-->
<mujoco model="lasship-2dof">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>

  <visual>
    <global offwidth="800" offheight="600"/>
  </visual>

  <default>
    <!-- roller bearings: no joint friction, damping or armature (paper 2.1) -->
    <joint type="hinge" axis="0 -1 0" damping="0" armature="0" frictionloss="0"/>
    <!-- the arm never touches anything: no contacts -->
    <geom contype="0" conaffinity="0" density="0"/>
    <site type="sphere" size="0.014" rgba="0.9 0.9 0.9 1"/>
    <default class="link">
      <geom type="capsule" size="0.03" rgba="0.85 0.55 0.15 1"/>
    </default>
    <default class="cylinder">
      <!-- rod-eye-to-base pin length is the tendon; width is only visual -->
      <tendon width="0.0125" rgba="0.2 0.35 0.7 1" limited="true" solreflimit="0.002 1"/>
    </default>
  </default>

  <worldbody>
    <light name="key" pos="0.3 -1.5 1.5" dir="-0.2 1 -1" directional="true"/>
    <geom name="floor" type="plane" pos="0 0 -0.7" size="1.2 0.6 0.01" rgba="0.3 0.3 0.32 1"/>
    <geom name="pedestal" type="box" pos="0.12 0 -0.42" size="0.2 0.05 0.03" rgba="0.4 0.4 0.45 1"/>
    <geom name="column" type="cylinder" fromto="0 0 -0.42 0 0 0" size="0.035" rgba="0.4 0.4 0.45 1"/>
    <!-- cylinder 1 base pivot: 0.45 m from the shoulder at -1.0108 rad from +x -->
    <site name="cylinder1_base" pos="0.23903 0 -0.38127"/>
    <camera name="side" pos="0.35 -2.2 0.1" xyaxes="1 0 0 0 0 1"/>

    <body name="link1" pos="0 0 0">
      <joint name="shoulder"/>
      <!-- 15 kg uniform rod of 0.60 m: I = m L^2 / 12 about its centre -->
      <inertial pos="0.30 0 0" mass="15" diaginertia="0.001 0.45 0.45"/>
      <geom name="link1" class="link" fromto="0 0 0 0.60 0 0"/>
      <!-- cylinder 1 rod eye, 0.15 m along link 1 -->
      <site name="cylinder1_eye" pos="0.15 0 0"/>
      <!-- cylinder 2 base pivot on link 1, a = 0.35 m back from the elbow -->
      <site name="cylinder2_base" pos="0.25 0 0"/>

      <body name="link2" pos="0.60 0 0">
        <joint name="elbow"/>
        <!-- 10 kg (with payload) uniform rod of 0.50 m -->
        <inertial pos="0.25 0 0" mass="10" diaginertia="0.001 0.208333333333 0.208333333333"/>
        <geom name="link2" class="link" fromto="0 0 0 0.50 0 0" size="0.025"/>
        <!-- cylinder 2 rod eye on link 2, b = 0.12 m from the elbow at 1.266 - pi rad,
             so that l^2 = a^2 + b^2 - 2 a b cos(q2 + 1.266) -->
        <site name="cylinder2_eye" pos="-0.0360119 0 -0.114469"/>
        <site name="tool" pos="0.50 0 0" size="0.02" rgba="0.9 0.2 0.2 1"/>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- l_min = 0.35 m retracted, 0.55 m extended (stroke 0.200 m) -->
    <spatial name="cylinder1" class="cylinder" range="0.35 0.55">
      <site site="cylinder1_base"/>
      <site site="cylinder1_eye"/>
    </spatial>
    <!-- l_min = l(q2 = 1.2) - 0.2 = 0.249943 m: full extension at q2 = 1.2 rad -->
    <spatial name="cylinder2" class="cylinder" range="0.249943 0.449943">
      <site site="cylinder2_base"/>
      <site site="cylinder2_eye"/>
    </spatial>
  </tendon>

  <actuator>
    <!-- ctrl = load force f_L = f_H - f_f in N, set every step from Python -->
    <motor name="cylinder1" tendon="cylinder1" gear="1" ctrllimited="false"/>
    <motor name="cylinder2" tendon="cylinder2" gear="1" ctrllimited="false"/>
  </actuator>
</mujoco>
