<!--
  Isolated validation bench: the testbed's differential cylinder and servo
  valve driving a mass on a slide with viscous damping, no lever (as fluid-power
  tools validate a component on its own). x = piston axis, SI units.
  bbw_mj.rig.spec.build_bench_spec sets the stroke, friction, masses and the
  actuator from a testbed's parameters; the values here are its defaults.  The
  class names match models/testbed.xml, whose cylinder this is.
-->
<mujoco model="bbw_cylinder_bench">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="1e-5" integrator="Euler" gravity="0 0 0">
    <flag contact="disable"/>
  </option>

  <default>
    <default class="bench">
      <!-- Visual geoms only: no contacts, no mass (inertials are explicit). -->
      <geom contype="0" conaffinity="0" density="0"/>
      <default class="stiff">
        <!-- As in models/testbed.xml: solref = (time constant 2e-4 s, damping
             ratio 1), solimp = (dmin 0.9999, dmax 0.9999, width 1e-4 m,
             midpoint 0.5, power 2) for the end stops and the dry friction. -->
        <joint solreflimit="0.0002 1" solimplimit="0.9999 0.9999 0.0001 0.5 2"
               solreffriction="0.0002 1" solimpfriction="0.9999 0.9999 0.0001 0.5 2"/>
        <default class="piston">
          <!-- Stroke end stops; seal friction eq. (3): a_f = 400 N s/m as joint
               damping, b_f = 40 N as frictionloss. -->
          <joint type="slide" axis="1 0 0" limited="true" damping="400" frictionloss="40"/>
        </default>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="barrel" childclass="bench">
      <geom type="cylinder" fromto="-0.06 0 0  0.01 0 0" size="0.0175" rgba="0.7 0.7 0.72 0.6"/>
    </body>
    <!-- Piston + load: m_piston 0.35 kg + load 5 kg by default. -->
    <body name="piston" childclass="bench">
      <joint name="piston_slide" class="piston" range="0 0.055"/>
      <inertial pos="0 0 0" mass="5.35" diaginertia="1e-6 1e-6 1e-6"/>
      <geom type="box" size="0.02 0.02 0.02" rgba="0.3 0.3 0.8 1"/>
    </body>
  </worldbody>

  <actuator>
    <!-- Same actuators as the rig (models/testbed.xml): ctrl of cylinder = U,
         ctrl of piston_force = p1 A1 - p2 A2, activations of chamber_1,
         chamber_2 = [p1, p2] (+ spool_position, spool_velocity). -->
    <general name="cylinder" joint="piston_slide" gainprm="0"
             ctrllimited="true" ctrlrange="-1 1"/>
    <motor name="piston_force" joint="piston_slide" ctrllimited="false"/>
    <general name="chamber_1" joint="piston_slide" dyntype="integrator" gainprm="0"
             ctrllimited="false" actlimited="false"/>
    <general name="chamber_2" joint="piston_slide" dyntype="integrator" gainprm="0"
             ctrllimited="false" actlimited="false"/>
  </actuator>

  <sensor>
    <jointpos name="piston_position" joint="piston_slide"/>
    <jointvel name="piston_velocity" joint="piston_slide"/>
    <actuatorfrc name="cylinder_force" actuator="piston_force"/>
  </sensor>

  <keyframe>
    <key name="rest" qpos="0.048" act="3483118.762 5075000"/>
  </keyframe>
</mujoco>
