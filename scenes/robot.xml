<!-- nomj differential-drive robot: a unicycle-like wheeled base.
     Frame: x forward, y left, z up; the root body origin sits on the wheel axle.
     Chassis: a 0.18 m radius disc (the planning radius), two driven wheels (radius 0.08 m,
     track 0.34 m) on the centre axle, and two frictionless ball casters, front and rear, on the
     long axis (the layout of Kobuki/TurtleBot-class bases): the centre of mass lies inside the
     support polygon whichever way the base accelerates. With one rear caster the base pitched
     onto its front edge (up to 20 deg, nomj issue 9), and its tilted lidar ring saw the floor.
     The casters clear the floor by 2 mm at rest, so the wheels carry the weight (traction) and
     a caster touches only when the base pitches by more than ~0.8 deg (with 1 mm they took load
     in sharp turns, the wheels slipped, and tracking of fast unicycle plans was 4x worse). Masses and inertias are
     those of the stated primitives (explicit masses; MuJoCo derives the inertias).
     The casters are sprung: solref "0.2 1" (a critically damped contact of 0.2 s time constant, a
     caster on a compliant mount) in place of MuJoCo's stiff default (0.02 s). With the stiff default
     the base pitched onto a caster, bounced off it, and the wheels left the floor: at a constant
     1.36 m/s wheel command on the flat floor, at the 5 ms step, the base averaged 0.89 m/s (swinging
     0.17-1.24), its wheels off the floor 56 % of the time (a 1.0 m/s command: 0.83 m/s, 27 %); at the
     stress tier's 12.5 ms step, 0.28 m/s (70 %). Sprung, the same commands give 1.33 m/s (std 0.03) and
     0.98 m/s at 5 ms, 1.31 m/s at 12.5 ms (0.1 s still hopped there); braking at 3 m/s^2 the base
     pitches by 4 deg at most, a caster 7 mm into its contact (docs/results.md, The robot no longer
     hops; tests/test_sim.py holds it). -->
<mujoco model="nomj_robot">
  <default>
    <default class="robot">
      <geom contype="2" conaffinity="1" group="3" rgba="0.15 0.35 0.75 1"/>
      <default class="wheel">
        <geom type="cylinder" size="0.08 0.02" zaxis="0 1 0" mass="0.6" friction="1.0 0.01 0.001"
              condim="3" rgba="0.1 0.1 0.1 1"/>
        <joint type="hinge" axis="0 1 0" damping="0.01" armature="0.002"/>
      </default>
    </default>
  </default>
  <worldbody>
    <body name="robot" pos="0 0 0.08" childclass="robot">
      <freejoint name="robot_root"/>
      <geom name="chassis" type="cylinder" size="0.18 0.04" pos="0 0 0.02" mass="6.0"/>
      <geom name="mast" type="box" size="0.06 0.04 0.06" pos="0.08 0 0.12" mass="0.5" rgba="0.95 0.6 0.1 1"/>
      <geom name="caster_front" type="sphere" size="0.03" pos="0.14 0 -0.048" mass="0.1" condim="1"
            friction="0 0 0" solref="0.2 1" rgba="0.4 0.4 0.4 1"/>
      <geom name="caster_rear" type="sphere" size="0.03" pos="-0.14 0 -0.048" mass="0.1" condim="1"
            friction="0 0 0" solref="0.2 1" rgba="0.4 0.4 0.4 1"/>
      <site name="robot_center" pos="0 0 0.12" size="0.01"/>
      <camera name="chase" mode="trackcom" pos="-1.6 0 1.2" xyaxes="0 -1 0 0.6 0 0.8" fovy="60"/>
      <body name="wheel_left" pos="0 0.17 0">
        <joint name="wheel_left" class="wheel"/>
        <geom name="wheel_left" class="wheel"/>
      </body>
      <body name="wheel_right" pos="0 -0.17 0">
        <joint name="wheel_right" class="wheel"/>
        <geom name="wheel_right" class="wheel"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <!-- wheel speed servos: torque = kv (ω_cmd - ω), limited to ±4 N·m (≈ 50 N at the rim) -->
    <velocity name="wheel_left" joint="wheel_left" kv="1.5" ctrlrange="-40 40" forcerange="-4 4"/>
    <velocity name="wheel_right" joint="wheel_right" kv="1.5" ctrlrange="-40 40" forcerange="-4 4"/>
  </actuator>
</mujoco>
