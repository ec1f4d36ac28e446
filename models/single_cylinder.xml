<!--
  single-cylinder: one link on one hinge, lifted by one hydraulic cylinder - the smallest
  hydrocascade rig (rig TOML: single_cylinder.toml; walked through in docs/rigs.md).

  A lab rig of the size of the paper's test arm: a 0.80 m steel beam (8 kg, an
  80 x 40 x 4 mm rectangular tube with its bearing housing) with a 12 kg weight stack
  0.75 m out, on a hinge at the origin, in the vertical x-z plane, gravity -z. The hinge
  turns about -y, so that at angle q the beam points along (cos q, 0, sin q) and a
  positive angle lifts it. Inertia about the hinge 8.481 kg m^2, gravity torque
  119.7 N m cos q.

  The cylinder and its mount are those of the paper's joint 1 (a Bosch Rexroth
  CDT3MP5/25/18/200): base pin fixed 0.45 m from the hinge at -1.0108 rad from +x,
  rod eye on the beam 0.15 m from the hinge, 0.35 m pin to pin fully retracted, stroke
  0.200 m (the stroke covers q in about [-0.30, 1.17] rad). The cylinder is a straight
  spatial tendon from site "cylinder_base" to site "cylinder_eye"; its range is the end
  stops (l = l_min + y, y = 0 retracted) and the motor "cylinder" on it carries the
  load force f_L (N, positive extends) that hydrocascade computes every step.

  SI units throughout: m, kg, s, rad, N. No contacts; no joint damping or friction (the
  friction lives in the cylinder, single_cylinder.toml).
-->
<mujoco model="single-cylinder">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>

  <default>
    <joint type="hinge" axis="0 -1 0" damping="0" armature="0" frictionloss="0"/>
    <geom contype="0" conaffinity="0" density="0"/>
    <site type="sphere" size="0.014" rgba="0.9 0.9 0.9 1"/>
  </default>

  <worldbody>
    <light name="key" pos="0.3 -1.5 1.5" dir="-0.2 1 -1" directional="true"/>
    <geom name="floor" type="plane" pos="0 0 -0.7" size="1.2 0.6 0.01" rgba="0.3 0.3 0.32 1"/>
    <geom name="column" type="box" pos="0.05 0 -0.36" size="0.05 0.04 0.34" rgba="0.4 0.4 0.45 1"/>
    <geom name="base_bracket" type="box" pos="0.2 0 -0.40" size="0.06 0.04 0.03" rgba="0.4 0.4 0.45 1"/>
    <!-- cylinder base pin: 0.45 m from the hinge at -1.0108 rad from +x -->
    <site name="cylinder_base" pos="0.23903 0 -0.38127"/>
    <camera name="side" pos="0.35 -2.2 0.1" xyaxes="1 0 0 0 0 1"/>

    <body name="beam" pos="0 0 0">
      <joint name="hinge"/>
      <!-- 8 kg uniform beam, 0.80 x 0.04 x 0.08 m: I = m (a^2 + b^2) / 12 about its centre -->
      <inertial pos="0.40 0 0" mass="8" diaginertia="0.005333 0.43093 0.42773"/>
      <geom name="beam" type="box" pos="0.40 0 0" size="0.40 0.02 0.04" rgba="0.85 0.55 0.15 1"/>
      <!-- cylinder rod eye on the beam, 0.15 m from the hinge -->
      <site name="cylinder_eye" pos="0.15 0 0"/>
      <body name="payload" pos="0.75 0 0">
        <!-- 12 kg weight stack, a 0.1 m cube: I = m (a^2 + a^2) / 12 -->
        <inertial pos="0 0 0" mass="12" diaginertia="0.02 0.02 0.02"/>
        <geom name="payload" type="box" size="0.05 0.05 0.05" rgba="0.35 0.35 0.4 1"/>
        <site name="tool" pos="0.05 0 0" size="0.02" rgba="0.9 0.2 0.2 1"/>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- l_min = 0.35 m fully retracted, l_max = 0.55 m fully extended: stroke 0.200 m -->
    <spatial name="cylinder" range="0.35 0.55" limited="true" solreflimit="0.002 1"
             width="0.0125" rgba="0.2 0.35 0.7 1">
      <site site="cylinder_base"/>
      <site site="cylinder_eye"/>
    </spatial>
  </tendon>

  <actuator>
    <!-- ctrl = load force f_L = f_H - f_f in N, written every step by hydrocascade -->
    <motor name="cylinder" tendon="cylinder" gear="1" ctrllimited="false"/>
  </actuator>
</mujoco>
