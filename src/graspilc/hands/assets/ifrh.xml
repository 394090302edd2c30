<!--
  The Integrated-Finger Robotic Hand (IFRH) of graspilc, with its three test objects.

  Units: metres, kilograms, seconds, radians (MJCF defaults). Every number is explained
  here or in README.md beside this file, which lists the sources and the calibration.

  Frame: z up, the palm in the x-z plane facing +y. Fingers rise along +z from the top
  of the palm and flex toward +y; the thumb leaves the palm face along +y near its lower
  edge and flexes toward +z, so it opposes the fingers around an object lying along x.

  One finger = a chain of bodies on hinges (the elastic knuckles: stiffness and damping
  about a rest angle), a fingertip pad geom (the FSR's 40 mm^2), a servo on its own
  hinge, and a fixed tendon (the PLA band) coupling servo and knuckles:
      L = r_p * servo - r_j * (q1 + q2 [+ q3])
  with a one-sided spring: force only when L exceeds its upper springlength (the band is
  stretched); inside the dead band (slack) the force is exactly zero, so it never pushes.

  The time step is set by graspilc.hands.mujoco (a divisor of the 0.0568 s control period).
-->
<mujoco model="ifrh">
  <compiler angle="radian" autolimits="true"/>
  <!-- implicitfast: joint and actuator damping integrated implicitly (the servos'
       motor damping is large for their inertia). Newton solver, few iterations: the
       model is small and the constraint set changes slowly. -->
  <option timestep="0.002" integrator="implicitfast" solver="Newton" iterations="20"
          ls_iterations="10" tolerance="1e-8" gravity="0 0 -9.81"/>
  <size memory="2M"/>
  <visual>
    <global offwidth="640" offheight="480" azimuth="135" elevation="-20"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
  </visual>

  <default>
    <!-- Hand geoms collide with objects only (contype 1 / conaffinity 2): a printed hand
         does not collide with itself in these grasps, and skipping those pairs is cheap.
         Rigid contact: a time constant of about two physics steps and impedance
         0.99-0.995 (about 0.05 mm of penetration at 10 N). Friction 0.8: PLA on cotton
         thread and wood. -->
    <geom contype="1" conaffinity="2" condim="3" friction="0.8 0.005 0.0001"
          solref="0.004 1" solimp="0.99 0.995 0.0005" density="620" rgba="0.92 0.9 0.85 1"/>
    <default class="knuckle">
      <!-- Elastic knuckle: printed flexure. stiffness 0.02 N m/rad (a TPU strip
           10 x 2 x 5 mm, E ~ 26 MPa: E I / l ~ 0.035 N m/rad, printed thinner), rest
           angle 5 degrees of flexion, damping 0.002 N m s/rad, range 0..100 degrees. -->
      <joint type="hinge" axis="-1 0 0" stiffness="0.02" springref="0.0873" damping="0.002"
             range="0 1.745" armature="1e-6"/>
    </default>
    <default class="pad">
      <!-- Fingertip pad over the FSR: 6.3 x 6.3 mm = 40 mm^2, the sensor's area, on the
           palm side of the distal phalanx; 1 g with its silicone cover. Friction 1.0:
           silicone on thread or wood. Only this geom's contacts load the FSR. -->
      <geom type="box" size="0.00316 0.001 0.00316" rgba="0.2 0.2 0.2 1" mass="0.001"
            friction="1.0 0.005 0.0001"/>
    </default>
    <!-- A hobby servo is two joints: its motor (rotor and gears reflected to the output
         shaft: the armature; back-EMF: damping = stall torque / no-load speed) and its
         output shaft with the horn and the potentiometer, coupled by the gear train
         (the tendon *_gear: stiff, with the gear backlash as its slack). The datasheet
         figures are in graspilc.hands.servo, which writes the motor's armature, damping
         and torque, the gear's backlash and stiffness into the compiled model; the
         values here are the nominal ones. Output shaft: the horn, the last gear and the
         pot, a bearing's light damping. -->
    <default class="servo_sg90">
      <joint type="hinge" axis="0 0 1" range="0 3.1416" damping="0.0005" armature="2e-5"/>
    </default>
    <default class="servo_mg995">
      <joint type="hinge" axis="0 0 1" range="0 3.1416" damping="0.003" armature="1.5e-4"/>
    </default>
    <default class="motor_sg90">
      <joint type="hinge" axis="0 0 1" damping="0.0168" armature="1.5e-4"/>
    </default>
    <default class="motor_mg995">
      <joint type="hinge" axis="0 0 1" damping="0.162" armature="1e-3"/>
    </default>
    <default class="phalanx">
      <geom type="capsule" size="0.008"/>
    </default>
    <default class="object">
      <geom contype="2" conaffinity="1" rgba="0.75 0.55 0.35 1"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.3 0.35 0.4" rgb2="0.25 0.3 0.35"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <light pos="0.2 0.3 0.4" dir="-0.5 -0.6 -0.6"/>
    <geom name="floor" type="plane" pos="0 0 -0.12" size="0.4 0.4 0.01" material="floor"
          contype="0" conaffinity="0"/>
    <!-- Palm: 80 mm wide, 90 mm tall, 22 mm thick (small adult hand, ISO 7250 order of
         magnitude: hand breadth 75-85 mm). Fixed: the hand is mounted on a stand. -->
    <geom name="palm" type="box" size="0.040 0.011 0.045" rgba="0.85 0.85 0.8 1"/>

    <!-- Servo shafts (inside the forearm below the palm; the cable path to them is the
         fixed tendon, so only their angle matters). -->
    <body name="thumb_servo" pos="-0.025 0 -0.07">
      <joint name="thumb_servo" class="servo_mg995"/>
      <geom type="cylinder" size="0.012 0.004" contype="0" conaffinity="0" rgba="0.1 0.1 0.6 1"/>
    </body>
    <body name="thumb_motor" pos="-0.025 0 -0.07">
      <joint name="thumb_motor" class="motor_mg995"/>
      <inertial pos="0 0 0" mass="0.001" diaginertia="1e-8 1e-8 1e-8"/>
    </body>
    <body name="index_servo" pos="-0.027 0 -0.085">
      <joint name="index_servo" class="servo_sg90"/>
      <geom type="cylinder" size="0.010 0.003" contype="0" conaffinity="0" rgba="0.1 0.1 0.6 1"/>
    </body>
    <body name="index_motor" pos="-0.027 0 -0.085">
      <joint name="index_motor" class="motor_sg90"/>
      <inertial pos="0 0 0" mass="0.001" diaginertia="1e-8 1e-8 1e-8"/>
    </body>
    <body name="middle_servo" pos="-0.009 0 -0.085">
      <joint name="middle_servo" class="servo_sg90"/>
      <geom type="cylinder" size="0.010 0.003" contype="0" conaffinity="0" rgba="0.1 0.1 0.6 1"/>
    </body>
    <body name="middle_motor" pos="-0.009 0 -0.085">
      <joint name="middle_motor" class="motor_sg90"/>
      <inertial pos="0 0 0" mass="0.001" diaginertia="1e-8 1e-8 1e-8"/>
    </body>
    <body name="ring_servo" pos="0.009 0 -0.085">
      <joint name="ring_servo" class="servo_sg90"/>
      <geom type="cylinder" size="0.010 0.003" contype="0" conaffinity="0" rgba="0.1 0.1 0.6 1"/>
    </body>
    <body name="ring_motor" pos="0.009 0 -0.085">
      <joint name="ring_motor" class="motor_sg90"/>
      <inertial pos="0 0 0" mass="0.001" diaginertia="1e-8 1e-8 1e-8"/>
    </body>
    <body name="little_servo" pos="0.027 0 -0.085">
      <joint name="little_servo" class="servo_sg90"/>
      <geom type="cylinder" size="0.010 0.003" contype="0" conaffinity="0" rgba="0.1 0.1 0.6 1"/>
    </body>
    <body name="little_motor" pos="0.027 0 -0.085">
      <joint name="little_motor" class="motor_sg90"/>
      <inertial pos="0 0 0" mass="0.001" diaginertia="1e-8 1e-8 1e-8"/>
    </body>

    <!-- Thumb: proximal 34 mm, distal 30 mm, 9 mm radius; local z along world +y,
         local y (flexion side) along world +z. -->
    <body name="thumb_1" pos="-0.022 0.011 -0.020" xyaxes="-1 0 0 0 0 1">
      <joint name="thumb_1" class="knuckle" stiffness="0.03"/>
      <geom class="phalanx" fromto="0 0 0 0 0 0.034" size="0.009"/>
      <body name="thumb_2" pos="0 0 0.034">
        <joint name="thumb_2" class="knuckle" stiffness="0.03"/>
        <geom class="phalanx" fromto="0 0 0 0 0 0.024" size="0.009"/>
        <body name="thumb_pad" pos="0 0.0095 0.022">
          <geom name="thumb_pad" class="pad"/>
        </body>
      </body>
    </body>

    <!-- Index: 40 / 24 / 20 mm. -->
    <body name="index_1" pos="-0.027 0 0.045">
      <joint name="index_1" class="knuckle"/>
      <geom class="phalanx" fromto="0 0 0 0 0 0.040"/>
      <body name="index_2" pos="0 0 0.040">
        <joint name="index_2" class="knuckle"/>
        <geom class="phalanx" fromto="0 0 0 0 0 0.024"/>
        <body name="index_3" pos="0 0 0.024">
          <joint name="index_3" class="knuckle"/>
          <geom class="phalanx" fromto="0 0 0 0 0 0.014"/>
          <body name="index_pad" pos="0 0.0085 0.013">
            <geom name="index_pad" class="pad"/>
          </body>
        </body>
      </body>
    </body>

    <!-- Middle: 44 / 27 / 21 mm. -->
    <body name="middle_1" pos="-0.009 0 0.045">
      <joint name="middle_1" class="knuckle"/>
      <geom class="phalanx" fromto="0 0 0 0 0 0.044"/>
      <body name="middle_2" pos="0 0 0.044">
        <joint name="middle_2" class="knuckle"/>
        <geom class="phalanx" fromto="0 0 0 0 0 0.027"/>
        <body name="middle_3" pos="0 0 0.027">
          <joint name="middle_3" class="knuckle"/>
          <geom class="phalanx" fromto="0 0 0 0 0 0.015"/>
          <body name="middle_pad" pos="0 0.0085 0.014">
            <geom name="middle_pad" class="pad"/>
          </body>
        </body>
      </body>
    </body>

    <!-- Ring: 41 / 26 / 20 mm. -->
    <body name="ring_1" pos="0.009 0 0.045">
      <joint name="ring_1" class="knuckle"/>
      <geom class="phalanx" fromto="0 0 0 0 0 0.041"/>
      <body name="ring_2" pos="0 0 0.041">
        <joint name="ring_2" class="knuckle"/>
        <geom class="phalanx" fromto="0 0 0 0 0 0.026"/>
        <body name="ring_3" pos="0 0 0.026">
          <joint name="ring_3" class="knuckle"/>
          <geom class="phalanx" fromto="0 0 0 0 0 0.014"/>
          <body name="ring_pad" pos="0 0.0085 0.013">
            <geom name="ring_pad" class="pad"/>
          </body>
        </body>
      </body>
    </body>

    <!-- Little: 33 / 20 / 18 mm, 7 mm radius. -->
    <body name="little_1" pos="0.027 0 0.045">
      <joint name="little_1" class="knuckle"/>
      <geom class="phalanx" fromto="0 0 0 0 0 0.033" size="0.007"/>
      <body name="little_2" pos="0 0 0.033">
        <joint name="little_2" class="knuckle"/>
        <geom class="phalanx" fromto="0 0 0 0 0 0.020" size="0.007"/>
        <body name="little_3" pos="0 0 0.020">
          <joint name="little_3" class="knuckle"/>
          <geom class="phalanx" fromto="0 0 0 0 0 0.012" size="0.007"/>
          <body name="little_pad" pos="0 0.0075 0.011">
            <geom name="little_pad" class="pad"/>
          </body>
        </body>
      </body>
    </body>

    <!-- Objects: static bodies (no joint), placed by graspilc.hands.mujoco.OBJECTS; the
         ones not in use are switched off (no collision, invisible). -->
    <!-- Spool of thread: 2.25 in = 57.15 mm diameter, 63.5 mm long, axis along x.
         Wound thread over a rigid core: rigid contact. -->
    <body name="spool" pos="0 0.045 0.04">
      <geom name="spool" class="object" type="cylinder" size="0.028575 0.03175"
            zaxis="1 0 0" rgba="0.8 0.2 0.25 1"/>
    </body>
    <!-- Stress ball: 63.5 mm (2.5 in) polyurethane foam sphere. Soft contact: time
         constant 20 ms, impedance 0.9..0.98 over 8 mm of penetration (foam stiffens
         as it is squeezed). -->
    <body name="ball" pos="0 0.05 0.04">
      <geom name="ball" class="object" type="sphere" size="0.03175"
            solref="0.02 1" solimp="0.9 0.98 0.008" rgba="0.95 0.75 0.1 1"/>
    </body>
    <!-- Wooden dowel: 1/2 in = 12.7 mm diameter hardwood rod, 300 mm long, axis along x. -->
    <body name="dowel" pos="0 0.03 0.04">
      <geom name="dowel" class="object" type="cylinder" size="0.00635 0.15" zaxis="1 0 0"/>
    </body>
  </worldbody>

  <tendon>
    <!-- PLA band: E = 3.5 GPa. Fingers: 1 mm^2, ~150 mm from servo to fingertip:
         E A / l ~ 23 kN/m. Thumb: 2 mm^2 over ~90 mm (its servo sits close under the
         thumb): ~78 kN/m, 80 kN/m used (calibrated, README.md). Pulley (horn) radius
         r_p: 10 mm on the SG90, 12 mm on the MG995. Moment arms about the knuckles:
         thumb 12 mm at the base (the band runs through a guide on the thick thenar side)
         and 4 mm at the distal knuckle, so the thumb closes from its base and presses
         with its pad instead of curling its tip. Fingers, same principle over three
         knuckles, MCP 12 mm (guide boss on the palmar side of the finger), PIP and DIP
         channels sized per finger: index 12 / 7 / 3.5, middle 12 / 9 / 3.5, ring
         12 / 8 / 3.5, little 12 / 7 / 2.75 mm. With equal 5 mm arms the distal knuckle
         curled and the pad rolled off (0.3-1 N whatever the servo did). With 12 / 8 / 4 on
         every finger the pad pressed, but did not hold: MuJoCo's soft friction lets a pad
         creep along the object under a steady tangential load (about 1 mm/s at 0.3 N on
         these light fingers; a silicone pad at friction 1 sticks), and the creep let the
         distal knuckle flex and the base one open, which shortens the band's stretch, so
         the pad unloaded (little finger on the spool: 3.1 -> 1.6 N in 5 s at a constant
         command). The smaller PIP / DIP arms make that creep path stretch the band instead
         of relaxing it, so the force holds (README.md, "Pad creep"). What a finger can
         reach is set by the base knuckle: pad force ~ T r_1 / a_1 with T <= 0.176 N m /
         10 mm = 17.6 N and a_1 ~ 50 mm (the pad's lever about the MCP on the spool):
         ~4 N at stall (README.md, "finger force capacity").
         Upper springlength = -sum(r_j * rest angle): the band is just taut with the
         hand open at rest; below it (slack) there is no force at all. -->
    <fixed name="thumb_cable" stiffness="80000" springlength="-10 -0.0013968">
      <joint joint="thumb_servo" coef="0.012"/>
      <joint joint="thumb_1" coef="-0.012"/>
      <joint joint="thumb_2" coef="-0.004"/>
    </fixed>
    <fixed name="index_cable" stiffness="23000" springlength="-10 -0.0019642">
      <joint joint="index_servo" coef="0.010"/>
      <joint joint="index_1" coef="-0.0120"/>
      <joint joint="index_2" coef="-0.0070"/>
      <joint joint="index_3" coef="-0.0035"/>
    </fixed>
    <fixed name="middle_cable" stiffness="23000" springlength="-10 -0.0021389">
      <joint joint="middle_servo" coef="0.010"/>
      <joint joint="middle_1" coef="-0.0120"/>
      <joint joint="middle_2" coef="-0.0090"/>
      <joint joint="middle_3" coef="-0.0035"/>
    </fixed>
    <fixed name="ring_cable" stiffness="23000" springlength="-10 -0.0020516">
      <joint joint="ring_servo" coef="0.010"/>
      <joint joint="ring_1" coef="-0.0120"/>
      <joint joint="ring_2" coef="-0.0080"/>
      <joint joint="ring_3" coef="-0.0035"/>
    </fixed>
    <fixed name="little_cable" stiffness="23000" springlength="-10 -0.0018988">
      <joint joint="little_servo" coef="0.010"/>
      <joint joint="little_1" coef="-0.0120"/>
      <joint joint="little_2" coef="-0.0070"/>
      <joint joint="little_3" coef="-0.0027"/>
    </fixed>
    <!-- Gear trains: motor angle minus output angle, slack within the backlash
         (springlength = -+ half of it), stiff outside it (the teeth in mesh: full stall
         torque over about 2 degrees). Written by graspilc.hands.servo. -->
    <fixed name="thumb_gear" stiffness="28.6" springlength="-0.0043633 0.0043633">
      <joint joint="thumb_motor" coef="1"/>
      <joint joint="thumb_servo" coef="-1"/>
    </fixed>
    <fixed name="index_gear" stiffness="5.0" springlength="-0.0087266 0.0087266">
      <joint joint="index_motor" coef="1"/>
      <joint joint="index_servo" coef="-1"/>
    </fixed>
    <fixed name="middle_gear" stiffness="5.0" springlength="-0.0087266 0.0087266">
      <joint joint="middle_motor" coef="1"/>
      <joint joint="middle_servo" coef="-1"/>
    </fixed>
    <fixed name="ring_gear" stiffness="5.0" springlength="-0.0087266 0.0087266">
      <joint joint="ring_motor" coef="1"/>
      <joint joint="ring_servo" coef="-1"/>
    </fixed>
    <fixed name="little_gear" stiffness="5.0" springlength="-0.0087266 0.0087266">
      <joint joint="little_motor" coef="1"/>
      <joint joint="little_servo" coef="-1"/>
    </fixed>
  </tendon>

  <actuator>
    <!-- The analog servo's motor: ctrl is the drive, -1..1 of full voltage, which
         graspilc.hands.mujoco sets each physics step from the servo's comparator and
         pulse stretcher (graspilc.hands.servo); gear = the stall torque (N m). -->
    <motor name="thumb_motor" joint="thumb_motor" gear="1.0" ctrlrange="-1 1"/>
    <motor name="index_motor" joint="index_motor" gear="0.176" ctrlrange="-1 1"/>
    <motor name="middle_motor" joint="middle_motor" gear="0.176" ctrlrange="-1 1"/>
    <motor name="ring_motor" joint="ring_motor" gear="0.176" ctrlrange="-1 1"/>
    <motor name="little_motor" joint="little_motor" gear="0.176" ctrlrange="-1 1"/>
    <!-- The idealised servo of earlier versions (MujocoHand(servo="ideal"), for
         comparison; switched off otherwise): a position loop on the horn, torque limited
         to the stall torque, kp = stall torque at 2 degrees of error, and a 60 ms
         first-order lag of its set point. -->
    <position name="thumb" joint="thumb_servo" kp="28.6" timeconst="0.06" forcerange="-1.0 1.0" ctrlrange="0 3.1416"/>
    <position name="index" joint="index_servo" kp="5.0" timeconst="0.06" forcerange="-0.176 0.176" ctrlrange="0 3.1416"/>
    <position name="middle" joint="middle_servo" kp="5.0" timeconst="0.06" forcerange="-0.176 0.176" ctrlrange="0 3.1416"/>
    <position name="ring" joint="ring_servo" kp="5.0" timeconst="0.06" forcerange="-0.176 0.176" ctrlrange="0 3.1416"/>
    <position name="little" joint="little_servo" kp="5.0" timeconst="0.06" forcerange="-0.176 0.176" ctrlrange="0 3.1416"/>
  </actuator>
</mujoco>
