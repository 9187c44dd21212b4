<!-- nomj arena: floor, lights, cameras and the robot. The scene builder (nomj.sim.scene) loads
     this file with mujoco.MjSpec, scales the floor to the task's arena, and adds walls,
     pedestrians and sensors. Positions here are for the default 10 m arena. -->
<mujoco model="nomj_arena">
  <compiler angle="radian"/>
  <!-- 5 ms steps with pyramidal cones: stable for the wheel contacts (solref timeconst 20 ms) and
       ~10 us per step, which leaves room for a real-time factor of several hundred -->
  <option timestep="0.005" integrator="implicitfast" cone="pyramidal"/>
  <visual>
    <global offwidth="1280" offheight="960"/>
    <quality shadowsize="2048"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="512" height="512"
             rgb1="0.92 0.92 0.92" rgb2="0.82 0.84 0.86"/>
    <material name="floor" texture="grid" texrepeat="10 10" reflectance="0.05"/>
    <material name="wall" rgba="0.32 0.32 0.34 1" specular="0" shininess="0"/>
    <material name="pedestrian" rgba="0.85 0.2 0.2 1"/>
  </asset>
  <include file="robot.xml"/>
  <worldbody>
    <light name="sun" pos="5 5 12" dir="0 0 -1" directional="true" diffuse="0.6 0.6 0.6" castshadow="false"/>
    <geom name="floor" type="plane" pos="5 5 0" size="6 6 0.1" material="floor" contype="1" conaffinity="2"
          friction="1.0 0.01 0.001" group="0"/>
    <camera name="top" pos="5 5 13.5" xyaxes="1 0 0 0 1 0" fovy="45"/>
  </worldbody>
</mujoco>
