<!-- The ASLquad of the paper: 0.65 kg, arm 0.3 m, docking pads front and back, a pen on the front.
     Frames: world z up, x towards the inspected surface; body FLU. The world geometry (wall, pipe-wall,
     obstacles) is added by hil.plant from the scenario. Rotor thrust is set by hil.plant through the
     four motor actuators (N); their first-order lag and the attitude loop live in hil.plant. -->
<mujoco model="aslquad">
  <compiler angle="radian"/>
  <!-- Elliptic friction cones: with pyramidal ones a pad sliding along the wall chatters (the touch
       sensor read 0 N on ~5 % of steps in a slide test, 45 % in closed-loop scanning). -->
  <option timestep="0.001" gravity="0 0 -9.81" integrator="implicitfast" cone="elliptic"/>
  <default>
    <geom contype="0" conaffinity="0" rgba="0.3 0.3 0.35 1"/>
    <default class="pad">
      <!-- solref 0.06 s / damping ratio 0.7 with impedance 0.2-0.5: a compliant pad (0.1 mm at 0.5 N, so
           the 50 Hz attitude steps of a controller do not unload it); an approach at <= 0.3 m/s settles
           within 0.1 mm of the wall, one at 1.2 m/s bounces ~1.4 cm off it (measured open loop, see
           tests/test_plant.py). The surfaces hil.plant adds use the same solref/solimp. -->
      <geom type="sphere" size="0.015" contype="1" conaffinity="1" condim="3" friction="0.1 0.005 0.0001"
            solref="0.06 0.7" solimp="0.2 0.5 0.001" rgba="0.1 0.1 0.1 1"/>
    </default>
  </default>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="20 20 0.1" contype="1" conaffinity="1" rgba="0.8 0.8 0.8 1"/>
    <body name="quad" pos="0 0 1">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="0.65" diaginertia="0.007 0.007 0.012"/>
      <geom name="hub" type="box" size="0.06 0.06 0.025" contype="1" conaffinity="1"/>
      <geom name="arm_a" type="capsule" fromto="-0.212 -0.212 0 0.212 0.212 0" size="0.008"/>
      <geom name="arm_b" type="capsule" fromto="-0.212 0.212 0 0.212 -0.212 0" size="0.008"/>
      <geom name="boom" type="capsule" fromto="-0.282 0 -0.042 0.282 0 -0.042" size="0.006"/>
      <geom name="pad_front" class="pad" pos="0.297 0 -0.042"/>
      <geom name="pad_back" class="pad" pos="-0.297 0 -0.042"/>
      <site name="imu" pos="0 0 0" size="0.01"/>
      <site name="pad_front" pos="0.297 0 -0.042" type="sphere" size="0.02"/>
      <site name="pad_back" pos="-0.297 0 -0.042" type="sphere" size="0.02"/>
      <site name="pen_tip" pos="0.312 0 -0.042" size="0.003" rgba="0 0 1 1"/>
      <!-- X configuration, rotor i at 45 + 90 i degrees; spin alternates, hence the yaw gear sign. -->
      <site name="rotor0" pos="0.212 0.212 0.03" size="0.1 0.005" type="cylinder" rgba="0.2 0.5 0.9 0.3"/>
      <site name="rotor1" pos="-0.212 0.212 0.03" size="0.1 0.005" type="cylinder" rgba="0.2 0.5 0.9 0.3"/>
      <site name="rotor2" pos="-0.212 -0.212 0.03" size="0.1 0.005" type="cylinder" rgba="0.2 0.5 0.9 0.3"/>
      <site name="rotor3" pos="0.212 -0.212 0.03" size="0.1 0.005" type="cylinder" rgba="0.2 0.5 0.9 0.3"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="rotor0" site="rotor0" gear="0 0 1 0 0 -0.016" ctrllimited="true" ctrlrange="0 5.58"/>
    <motor name="rotor1" site="rotor1" gear="0 0 1 0 0 0.016" ctrllimited="true" ctrlrange="0 5.58"/>
    <motor name="rotor2" site="rotor2" gear="0 0 1 0 0 -0.016" ctrllimited="true" ctrlrange="0 5.58"/>
    <motor name="rotor3" site="rotor3" gear="0 0 1 0 0 0.016" ctrllimited="true" ctrlrange="0 5.58"/>
  </actuator>
  <sensor>
    <touch name="touch_front" site="pad_front"/>
    <touch name="touch_back" site="pad_back"/>
    <accelerometer name="accel" site="imu"/>
    <gyro name="gyro" site="imu"/>
  </sensor>
</mujoco>
