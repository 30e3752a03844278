<!-- Scene for viewing the testbed in MuJoCo's viewer: the rig plus light and camera. -->
<mujoco model="bbw_scene">
  <include file="testbed.xml"/>

  <statistic center="0.1 0 -0.12" extent="0.4"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="90" elevation="0"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
  </asset>

  <worldbody>
    <light pos="0.1 -1 0.5" dir="0 1 -0.5" directional="true"/>
    <!-- Side view along +y: x (forward) to the right, z up. -->
    <camera name="side" pos="0.1 -0.8 -0.12" xyaxes="1 0 0 0 0 1"/>
  </worldbody>
</mujoco>
