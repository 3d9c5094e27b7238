<!-- The humanoid on a floor with friction, lights and a sky: what the pipeline
     simulates and renders. The tracking cameras "track" (front) and "side" are
     defined in humanoid.xml, on the root body. -->
<mujoco model="humanoid_scene">
  <include file="humanoid.xml"/>

  <visual>
    <global offwidth="1920" offheight="1080" azimuth="180" elevation="-10"/>
    <quality shadowsize="2048"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
    <map znear="0.02"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.7 0.9" rgb2="0.95 0.95 0.97"
             width="256" height="256"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.62 0.6 0.56" rgb2="0.52 0.5 0.47"
             width="512" height="512" mark="edge" markrgb="0.45 0.43 0.4"/>
    <material name="floor" texture="grid" texrepeat="8 8" texuniform="true" reflectance="0"/>
  </asset>

  <worldbody>
    <light name="key" pos="2 -2 4" dir="-0.45 0.45 -0.77" directional="true"
           diffuse="0.6 0.6 0.58" castshadow="false"/>
    <light name="fill" pos="-2 2 3" dir="0.5 -0.5 -0.7" directional="true"
           diffuse="0.25 0.25 0.27" castshadow="false"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="floor" contype="1" conaffinity="1"
          condim="3" friction="1.0 0.005 0.0001"/>
    <camera name="front" pos="4 0 1.1" xyaxes="0 1 0 -0.05 0 1" fovy="45"/>
  </worldbody>
</mujoco>
