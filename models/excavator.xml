<!--
  excavator: the front of a 2.8 t mini excavator (boom, arm or dipper stick, bucket)
  driven by its three cylinders, for hydrocascade (rig TOML: excavator.toml; sources,
  derivations and checks: docs/rigs.md).

  Planar, in the vertical x-z plane, gravity -z; the upper structure is fixed (no swing,
  no tracks moving). The origin is the boom foot pin, x points forward, the ground is
  0.70 m below the foot pin. All three hinges turn about -y, so that at angle q a link
  points along (cos q, 0, sin q) of its parent and a positive angle lifts it:

    boom    angle of the boom chord (foot pin -> arm pin, 2.40 m) above +x
    arm     angle of the arm (arm pin -> bucket pin, 1.445 m) relative to the boom chord;
            negative: the arm hangs below the boom, more negative: arm in (crowd)
    bucket  angle of the bucket (bucket pin -> tooth tip, 0.55 m) relative to the arm;
            negative: curl (the tip turns toward the arm's inner side), positive: dump

  Each cylinder is a straight spatial tendon from its base pin site "<name>_base" to
  its rod-eye site "<name>_eye"; the tendon's range is the cylinder's end stops
  (pin-to-pin length l = l_min + y, y = 0 fully retracted) and a plain motor of the
  same name carries the load force f_L (N, positive extends) that hydrocascade computes
  every step. Extending the boom cylinder lifts the boom, extending the arm cylinder
  pulls the arm in, extending the bucket cylinder curls the bucket.

  Simplification: the bucket cylinder drives the bucket directly (rod eye on a lug of
  the bucket, 0.275 m from the bucket pin) instead of through the guide link and
  H-link of the real four-bar; that gives 143 degrees of bucket rotation instead of
  about 180.

  Masses are estimates (none are published): welded steel box sections plus pin
  bosses for the links, tube + rod + heads for the cylinders; each cylinder's mass is
  split half and half onto the two bodies it connects, as a point mass at its pin. The
  bucket carries 110 kg of soil (0.07 m^3 heaped at 1600 kg/m^3), a body of its own
  ("soil") welded into the bucket: delete it or change its mass for an empty bucket.
  Inertias about each part's centre of mass are those of a uniform box of the part's
  outline (m (a^2 + b^2) / 12).

  SI units throughout: m, kg, s, rad, N. No contacts, no joint damping or friction:
  the friction lives in the cylinders (excavator.toml).
-->
<mujoco model="excavator">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>

  <visual>
    <global offwidth="1024" offheight="768"/>
  </visual>

  <default>
    <joint type="hinge" axis="0 -1 0" damping="0" armature="0" frictionloss="0"/>
    <geom contype="0" conaffinity="0" density="0"/>
    <site type="sphere" size="0.03" rgba="0.9 0.9 0.9 1"/>
    <default class="steel">
      <geom type="capsule" rgba="0.95 0.65 0.1 1"/>
    </default>
    <default class="cylinder">
      <tendon width="0.035" rgba="0.25 0.3 0.35 1" limited="true" solreflimit="0.002 1"/>
    </default>
    <!-- a lumped point mass (half a cylinder at one of its pins) -->
    <default class="pin_mass">
      <geom type="sphere" size="0.045" rgba="0.3 0.3 0.35 1"/>
    </default>
  </default>

  <worldbody>
    <light name="key" pos="1.5 -6 5" dir="-0.1 1 -0.8" directional="true"/>
    <geom name="ground" type="plane" pos="1.5 0 -0.70" size="5 2 0.01" rgba="0.45 0.38 0.3 1"/>
    <!-- upper structure and tracks, fixed: for the view only -->
    <geom name="house" type="box" pos="-1.05 0 0.15" size="0.75 0.55 0.45" rgba="0.95 0.65 0.1 1"/>
    <geom name="cab" type="box" pos="-0.95 0 1.05" size="0.45 0.45 0.5" rgba="0.2 0.22 0.25 0.6"/>
    <geom name="tracks" type="box" pos="-1.05 0 -0.45" size="0.85 0.7 0.25" rgba="0.15 0.15 0.15 1"/>
    <geom name="swing_bracket" type="box" pos="-0.1 0 -0.15" size="0.15 0.12 0.25" rgba="0.3 0.3 0.32 1"/>
    <!-- boom cylinder base pin on the swing bracket, 0.35 m below the foot pin -->
    <site name="boom_base" pos="0 0 -0.35"/>
    <camera name="side" pos="0.8 -7.5 0.6" xyaxes="1 0 0 0 0 1"/>

    <body name="boom" pos="0 0 0">
      <joint name="boom"/>
      <!-- structure 160 kg: box section 2.40 x 0.25 x 0.16 m, centre of mass above the
           chord (the boom is bent upward) -->
      <inertial pos="1.15 0 0.10" mass="160" diaginertia="1.17 78.0 77.1"/>
      <geom name="boom_lower" class="steel" fromto="0 0 0 1.20 0 0.32" size="0.09"/>
      <geom name="boom_upper" class="steel" fromto="1.20 0 0.32 2.40 0 0" size="0.08"/>
      <!-- boom cylinder rod eye on the boom's underside, 1.10 m from the foot pin,
           9 degrees below the chord -->
      <site name="boom_eye" pos="1.08646 0 -0.17208"/>
      <body name="boom_cylinder_rod" pos="1.08646 0 -0.17208">
        <!-- half of the boom cylinder, 30 kg -->
        <inertial pos="0 0 0" mass="15" diaginertia="0.012 0.012 0.012"/>
      </body>
      <!-- arm cylinder base pin on top of the boom, 1.20 m back from the arm pin,
           12 degrees above the chord -->
      <site name="arm_base" pos="1.22622 0 0.24949"/>
      <body name="arm_cylinder_tube" pos="1.22622 0 0.24949">
        <!-- half of the arm cylinder, 26 kg -->
        <inertial pos="0 0 0" mass="13" diaginertia="0.011 0.011 0.011"/>
        <geom class="pin_mass"/>
      </body>

      <body name="arm" pos="2.40 0 0">
        <joint name="arm"/>
        <!-- structure 84 kg: box section 1.78 (with the rear lever) x 0.20 x 0.12 m -->
        <inertial pos="0.50 0 0.04" mass="84" diaginertia="0.38 22.46 22.28"/>
        <geom name="arm" class="steel" fromto="-0.31385 0 0.10198 1.445 0 0" size="0.065"/>
        <!-- arm cylinder rod eye on the arm's rear lever, 0.33 m from the arm pin
             at 162 degrees from the arm axis -->
        <site name="arm_eye" pos="-0.31385 0 0.10198"/>
        <body name="arm_cylinder_rod" pos="-0.31385 0 0.10198">
          <inertial pos="0 0 0" mass="13" diaginertia="0.011 0.011 0.011"/>
        </body>
        <!-- bucket cylinder base pin on the arm's outer side, 1.10 m back from the
             bucket pin, 8 degrees off the arm axis -->
        <site name="bucket_base" pos="0.35571 0 0.15309"/>
        <body name="bucket_cylinder_tube" pos="0.35571 0 0.15309">
          <!-- half of the bucket cylinder, 20 kg -->
          <inertial pos="0 0 0" mass="10" diaginertia="0.008 0.008 0.008"/>
          <geom class="pin_mass" size="0.04"/>
        </body>

        <body name="bucket" pos="1.445 0 0">
          <joint name="bucket"/>
          <!-- shell 61 kg (6 mm plate, 0.45 m wide, with teeth and pin bosses);
               the shell bulges on the outer (+z) side of the pin-to-tip line -->
          <inertial pos="0.27 0 0.12" mass="61" diaginertia="1.65 2.16 2.57"/>
          <geom name="bucket_back" type="box" pos="0.20 0 0.17" size="0.21 0.225 0.02"
                euler="0 -0.35 0" rgba="0.95 0.65 0.1 1"/>
          <geom name="bucket_floor" type="box" pos="0.44 0 0.10" size="0.12 0.225 0.02"
                euler="0 0.75 0" rgba="0.95 0.65 0.1 1"/>
          <geom name="bucket_lug" class="steel" fromto="0 0 0 -0.20112 0 0.18755" size="0.035"/>
          <!-- bucket cylinder rod eye on the bucket lug, 0.275 m from the bucket pin at
               137 degrees from the pin-to-tip line -->
          <site name="bucket_eye" pos="-0.20112 0 0.18755"/>
          <body name="bucket_cylinder_rod" pos="-0.20112 0 0.18755">
            <inertial pos="0 0 0" mass="10" diaginertia="0.008 0.008 0.008"/>
          </body>
          <site name="tip" pos="0.55 0 0" size="0.03" rgba="0.9 0.2 0.2 1"/>
          <body name="soil" pos="0.28 0 0.10">
            <!-- 110 kg of soil, a 0.35 x 0.45 x 0.28 m block -->
            <inertial pos="0 0 0" mass="110" diaginertia="2.58 1.84 2.98"/>
            <geom name="soil" type="ellipsoid" size="0.17 0.2 0.11" rgba="0.4 0.28 0.18 1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- boom cylinder 80/45 mm, stroke 0.555 m: l_min 0.855 m (boom at -42.3 deg),
         l_max 1.410 m (boom at +67.3 deg) -->
    <spatial name="boom" class="cylinder" range="0.855 1.410">
      <site site="boom_base"/>
      <site site="boom_eye"/>
    </spatial>
    <!-- arm cylinder 70/40 mm, stroke 0.580 m: l_min 0.925 m (arm out, -22.9 deg),
         l_max 1.505 m (arm in, -148.7 deg) -->
    <spatial name="arm" class="cylinder" range="0.925 1.505">
      <site site="arm_base"/>
      <site site="arm_eye"/>
    </spatial>
    <!-- bucket cylinder 60/35 mm, stroke 0.520 m: l_min 0.842 m (open, +17.4 deg),
         l_max 1.362 m (curled, -125.2 deg) -->
    <spatial name="bucket" class="cylinder" range="0.842 1.362">
      <site site="bucket_base"/>
      <site site="bucket_eye"/>
    </spatial>
  </tendon>

  <actuator>
    <!-- ctrl = load force f_L = f_H - f_f in N, written every step by hydrocascade -->
    <motor name="boom" tendon="boom" gear="1" ctrllimited="false"/>
    <motor name="arm" tendon="arm" gear="1" ctrllimited="false"/>
    <motor name="bucket" tendon="bucket" gear="1" ctrllimited="false"/>
  </actuator>
</mujoco>
