# Default parameters of perch's simulated multirotor (perch/sim/multirotor.py).
#
# Each entry: value, unit, a one-line description of what it acts on, and the
# source of the default. ArduPilot names are ArduCopter 4.x parameters
# (defaults read from AC_WPNav.cpp, AC_PosControl.cpp/.h, AC_AttitudeControl
# and ArduCopter/Parameters.cpp); ArduPilot stores most of them in cm, cm/s,
# cm/s/s or centidegrees, converted here to SI. "model" marks a modelling
# choice with no ArduPilot parameter behind it. See docs/simulator-models.md.

physics_rate_hz:
  value: 240
  unit: Hz
  description: fixed physics step rate; must be a multiple of every loop rate stepped with it
  source: model (240 = 8 x 30 fps camera, 12 x 20 Hz control; ArduCopter's own loop is 400 Hz)
gravity_m_s2:
  value: 9.80665
  unit: m/s^2
  description: gravitational acceleration along world -z
  source: standard gravity (ArduPilot GRAVITY_MSS)

# --- horizontal velocity controller (AC_PosControl NE axes) ---
velocity_time_constant_s:
  value: 0.5
  unit: s
  description: first-order lag of the shaped velocity target towards the set-point
  source: WPNAV_ACCEL / PSC_JERK_XY = 2.5 / 5, the gain ArduPilot's shape_vel_accel uses
accel_max_xy_m_s2:
  value: 2.5
  unit: m/s^2
  description: horizontal acceleration limit of the shaped target
  source: WPNAV_ACCEL 250 cm/s/s (guided velocity control takes it from wpnav)
jerk_max_xy_m_s3:
  value: 5.0
  unit: m/s^3
  description: horizontal jerk limit of the shaped target
  source: PSC_JERK_XY 5 m/s/s/s
speed_max_xy_m_s:
  value: 10.0
  unit: m/s
  description: horizontal set-points are clipped to this speed (safety cap)
  source: WPNAV_SPEED 1000 cm/s
pos_xy_p_1_s:
  value: 1.0
  unit: 1/s
  description: position-error gain of the horizontal controller (holds the integrated target)
  source: PSC_POSXY_P 1.0
vel_xy_p_1_s:
  value: 2.0
  unit: 1/s
  description: velocity-error gain of the horizontal controller
  source: PSC_VELXY_P 2.0
vel_xy_i_1_s2:
  value: 1.0
  unit: 1/s^2
  description: velocity-error integral gain (learns drag and steady wind)
  source: PSC_VELXY_I 1.0
vel_xy_imax_m_s2:
  value: 10.0
  unit: m/s^2
  description: limit of the horizontal integral term
  source: PSC_VELXY_IMAX 1000 cm/s/s
pos_error_max_xy_m:
  value: 2.0
  unit: m
  description: horizontal distance the position target may lead the vehicle (anti-windup)
  source: model (ArduPilot bounds it through its stopping distance)

# --- vertical controller (AC_PosControl U axis) ---
speed_up_m_s:
  value: 2.5
  unit: m/s
  description: climb-rate limit in guided mode
  source: WPNAV_SPEED_UP 250 cm/s (guided takes its vertical limits from wpnav)
speed_down_m_s:
  value: 1.5
  unit: m/s
  description: descent-rate limit in guided mode
  source: WPNAV_SPEED_DN 150 cm/s
accel_max_z_m_s2:
  value: 1.0
  unit: m/s^2
  description: vertical acceleration limit of the shaped target
  source: WPNAV_ACCEL_Z 100 cm/s/s
jerk_max_z_m_s3:
  value: 5.0
  unit: m/s^3
  description: vertical jerk limit of the shaped target
  source: PSC_JERK_Z 5 m/s/s/s
vertical_time_constant_s:
  value: 0.2
  unit: s
  description: first-order lag of the shaped climb-rate target towards the set-point
  source: WPNAV_ACCEL_Z / PSC_JERK_Z = 1 / 5 (as shape_vel_accel)
pos_z_p_1_s:
  value: 1.0
  unit: 1/s
  description: altitude-error gain
  source: PSC_POSZ_P 1.0
vel_z_p_1_s:
  value: 5.0
  unit: 1/s
  description: climb-rate-error gain
  source: PSC_VELZ_P 5.0
pos_error_max_z_m:
  value: 1.0
  unit: m
  description: vertical distance the altitude target may lead the vehicle (anti-windup)
  source: model

# --- attitude, yaw and thrust ---
angle_max_deg:
  value: 30.0
  unit: deg
  description: tilt limit; caps horizontal acceleration at g tan(angle_max)
  source: ANGLE_MAX 3000 cdeg
attitude_time_constant_s:
  value: 0.15
  unit: s
  description: first-order lag of roll and pitch towards the tilt the controller asks for
  source: ATC_INPUT_TC 0.15 s
yaw_rate_max_deg_s:
  value: 60.0
  unit: deg/s
  description: yaw-rate set-points are clipped to this rate
  source: ATC_SLEW_YAW 6000 cdeg/s (guided rate-heading input is slew-limited by it)
yaw_accel_max_deg_s2:
  value: 270.0
  unit: deg/s^2
  description: yaw angular acceleration limit
  source: ATC_ACCEL_Y_MAX 27000 cdeg/s/s
yaw_time_constant_s:
  value: 0.15
  unit: s
  description: first-order lag of the yaw rate towards the (clipped) set-point
  source: ATC_INPUT_TC 0.15 s
thrust_time_constant_s:
  value: 0.05
  unit: s
  description: lag of the collective thrust (motor and ESC spool response)
  source: model (typical 10 in propeller motor, 30-60 ms)
thrust_to_weight:
  value: 2.0
  unit: "1"
  description: maximum thrust over weight; caps the vertical acceleration
  source: model (DJI F550 class hexacopter)

# --- aerodynamics ---
drag_linear_1_s:
  value: 0.1
  unit: 1/s
  description: rotor (induced) drag, acceleration per m/s of air-relative velocity
  source: model (order of published multirotor rotor-drag coefficients, mass-normalised)
drag_quadratic_1_m:
  value: 0.025
  unit: 1/m
  description: body drag, acceleration per (m/s)^2 of air-relative speed
  source: model (g tan 30 deg / 15^2; 15 m/s is ArduPilot SITL's default multicopter terminal velocity)

# --- guided-mode rules, take-off and landing ---
guided_timeout_s:
  value: 3.0
  unit: s
  description: without a new velocity set-point for this long, the vehicle brakes to a stop and holds
  source: GUID_TIMEOUT 3 s
takeoff_speed_m_s:
  value: 2.5
  unit: m/s
  description: climb rate of a take-off command
  source: WPNAV_SPEED_UP 250 cm/s (guided take-off climbs at the wpnav climb speed)
land_speed_m_s:
  value: 0.5
  unit: m/s
  description: LAND-mode descent rate in the final stage
  source: LAND_SPEED 50 cm/s
land_speed_high_m_s:
  value: 1.5
  unit: m/s
  description: LAND-mode descent rate above land_alt_low_m
  source: LAND_SPEED_HIGH 0 = use WPNAV_SPEED_DN 150 cm/s
land_alt_low_m:
  value: 10.0
  unit: m
  description: height above the surface below which LAND descends at land_speed_m_s
  source: LAND_ALT_LOW 1000 cm
gear_height_m:
  value: 0.15
  unit: m
  description: height of the body origin (and camera) above the landing-gear feet
  source: model (DJI F550 with landing gear and a RealSense D435 under the frame)

# --- attitude as the autopilot reports it ---
attitude_rate_hz:
  value: 50.0
  unit: Hz
  description: rate of the autopilot's attitude stream (MAVLink ATTITUDE)
  source: model (a typical SR*_EXTRA1 stream rate requested by MAVROS)
attitude_latency_s:
  value: 0.02
  unit: s
  description: delay from the attitude sample to its arrival at the companion computer
  source: model (serial link at 921600 baud and scheduling, 10-30 ms)
attitude_noise_std_deg:
  value: 0.1
  unit: deg
  description: white noise on each reported roll and pitch sample (1 sigma)
  source: model (EKF attitude jitter of a damped Cube IMU)
attitude_bias_std_deg:
  value: 0.3
  unit: deg
  description: constant bias of reported roll and pitch, drawn once per vehicle (1 sigma)
  source: model (accelerometer calibration and frame-level residual)
