<!--
  bbw-mj pedal-simulator testbed (the rig), MuJoCo Menagerie style.

  Frame: x forward (the driver's push), z up, y = hinge axes. SI units, radians.
  Values are the reference testbed of shared/reference-testbed.md;
  bbw_mj.rig.spec.build_spec rebuilds every geometric, inertial and friction
  number below from a parameter file with MjSpec, so this file is the
  structure (names, classes, tree) plus readable defaults.  The constraint
  softness lives only in the default class "stiff" below and is not overwritten.

  The pedal hangs from hinge O (world origin); pushing turns it by phi > 0.
  The rod eye E sits on the lever at r1; the cylinder barrel swings about its
  mount C in front of the pedal, alpha below the horizontal at rest; the piston
  slides along the barrel axis, its coordinate s_k in [0, L] (0 = rod fully in),
  and its rod end is tied to E by an equality constraint (the loop closure).
  Gravity is neglected as in the paper (section IV).
-->
<mujoco model="bbw_testbed">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>

  <!-- Euler with the hydraulics' own semi-implicit pressure update; the step
       comes from the convergence study in docs/numerics.md. -->
  <option timestep="1e-5" integrator="Euler" gravity="0 0 0" cone="elliptic">
    <flag contact="disable"/>
  </option>

  <default>
    <default class="bbw">
      <!-- Visual geoms only: no contacts, no mass (inertials are explicit). -->
      <geom contype="0" conaffinity="0" group="1" density="0"/>
      <site group="2" size="0.004"/>
      <joint armature="0" damping="0" frictionloss="0"/>
      <default class="hinge">
        <joint type="hinge" axis="0 -1 0" limited="false"/>
      </default>
      <default class="stiff">
        <!-- Constraint softness of the steel parts: the loop closure (equality),
             the stroke's end stops (joint limit) and the seal's dry friction
             (frictionloss).  solref = (time constant 2e-4 s = 20 physics steps
             at 10 us, damping ratio 1); solimp = (dmin 0.9999, dmax 0.9999,
             width 1e-4 m, midpoint 0.5, power 2).  Residual loop gap 0.015 um
             at 2 kN (docs/model.md, tests/test_model.py::test_loop_gap_under_2kN). -->
        <equality solref="0.0002 1" solimp="0.9999 0.9999 0.0001 0.5 2"/>
        <joint solreflimit="0.0002 1" solimplimit="0.9999 0.9999 0.0001 0.5 2"
               solreffriction="0.0002 1" solimpfriction="0.9999 0.9999 0.0001 0.5 2"/>
        <default class="piston">
          <!-- End stops of the stroke: hard limits (steel on steel).
               Seal friction, eq. (3): viscous a_f = 400 N s/m as joint damping
               (integrated implicitly), Coulomb b_f = 40 N as MuJoCo's dry
               frictionloss constraint, which sticks below b_f. -->
          <joint type="slide" axis="1 0 0" limited="true" damping="400" frictionloss="40"/>
        </default>
      </default>
      <default class="lever">
        <geom type="capsule" size="0.006" rgba="0.25 0.3 0.35 1"/>
      </default>
      <default class="barrel">
        <geom type="cylinder" size="0.0175" rgba="0.7 0.7 0.72 0.6"/>
      </default>
      <default class="rod">
        <geom type="capsule" size="0.007" rgba="0.85 0.85 0.9 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <!-- Pedal lever: I_pedal = 0.03 kg m^2 about the hinge, of which the pad
         point mass (0.02 kg at r2 = 0.28 m) carries 0.001568 kg m^2. -->
    <body name="pedal" childclass="bbw">
      <joint name="pedal_hinge" class="hinge"/>
      <inertial pos="0 0 0" mass="0.5" diaginertia="0.028432 0.028432 0.028432"/>
      <geom name="lever" class="lever" fromto="0 0 0.02  0 0 -0.28"/>
      <!-- Rod eye E at r1 = 0.07 m below the hinge. -->
      <site name="rod_eye" pos="0 0 -0.07"/>
      <!-- Pad with the strain gauge: welded child body so that the force
           sensor measures what the driver transmits to the lever. Site x axis
           = direction of the push, perpendicular to the lever. -->
      <body name="pad" pos="0 0 -0.28">
        <inertial pos="0 0 0" mass="0.02" diaginertia="1e-7 1e-7 1e-7"/>
        <geom name="pad" type="box" size="0.006 0.03 0.02" rgba="0.1 0.1 0.1 1"/>
        <site name="pedal_pad" pos="0 0 0"/>
      </body>
    </body>

    <!-- Cylinder barrel pivoting about its mount C = E(0) + l_c0 (cos a, -sin a)
         = (0.241481, 0, -0.134705) m; its local x axis points from C to the rod
         eye at rest: a rotation of pi + alpha (alpha = 15 deg) about +y. -->
    <body name="cylinder" childclass="bbw" pos="0.241481 0 -0.134705"
          quat="-0.130526 0 0.991445 0">
      <joint name="cylinder_pivot" class="hinge" axis="0 1 0"/>
      <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
      <geom name="barrel" class="barrel" fromto="-0.01 0 0  0.15 0 0"/>
      <!-- Piston, rod and rod eye (m_piston = 0.35 kg, a point mass at the rod
           end). Slide coordinate = s_k; the rod end sits l_c0 - s_k0 = 0.202 m
           from C at s_k = 0, stroke L = 0.055 m. -->
      <body name="piston" pos="0.202 0 0">
        <joint name="piston_slide" class="piston" range="0 0.055"/>
        <inertial pos="0 0 0" mass="0.35" diaginertia="1e-8 1e-8 1e-8"/>
        <geom name="rod" class="rod" fromto="-0.202 0 0  0 0 0"/>
        <site name="rod_end" pos="0 0 0"/>
      </body>
    </body>
  </worldbody>

  <equality>
    <!-- Loop closure rod eye <-> rod end, softness of class "stiff": residual
         gap < 10 um at 2 kN rod force (tests/test_model.py, docs/model.md). -->
    <connect name="rod_linkage" class="stiff" site1="rod_eye" site2="rod_end"/>
  </equality>

  <actuator>
    <!-- The hydraulic cylinder on the piston slide, as plain actuators that
         bbw_mj/rig/plant.py drives between MuJoCo's mj_step1 and mj_step2
         (no callbacks; docs/numerics.md):
         - cylinder: ctrl = valve command U in [-1, 1]; no force, no state.
         - piston_force: ctrl = the step's force p1 A1 - p2 A2 in N (eq. 2),
           written by the plant each step; sensor cylinder_force reads it.
         - chamber_1, chamber_2: activations = chamber pressures p1, p2 in Pa
           (the plant writes each step's new values; ctrl stays 0, so MuJoCo's
           integrator leaves them as written).  With spool dynamics
           bbw_mj.rig.spec appends spool_position and spool_velocity (the spool
           position x and its rate), contiguous after p2. -->
    <general name="cylinder" joint="piston_slide" gainprm="0"
             ctrllimited="true" ctrlrange="-1 1"/>
    <motor name="piston_force" joint="piston_slide" ctrllimited="false"/>
    <general name="chamber_1" joint="piston_slide" dyntype="integrator" gainprm="0"
             ctrllimited="false" actlimited="false"/>
    <general name="chamber_2" joint="piston_slide" dyntype="integrator" gainprm="0"
             ctrllimited="false" actlimited="false"/>
  </actuator>

  <sensor>
    <!-- The potentiometer on the hinge. -->
    <jointpos name="pedal_angle" joint="pedal_hinge"/>
    <jointpos name="piston_position" joint="piston_slide"/>
    <jointvel name="piston_velocity" joint="piston_slide"/>
    <!-- Strain gauge in the pad: 3-axis force in the pedal_pad site frame;
         x is the pad force perpendicular to the lever. -->
    <force name="pad_force" site="pedal_pad"/>
    <actuatorfrc name="cylinder_force" actuator="piston_force"/>
  </sensor>

  <keyframe>
    <!-- Rest pose: pedal up, loop closed, piston at s_k0 = 0.048 m; chamber
         pressures balanced with p2 at mid supply
         (bbw_mj.physics.hydraulics.rest_pressures). -->
    <key name="rest" qpos="0 0 0.048" act="3483118.762 5075000"/>
  </keyframe>
</mujoco>
