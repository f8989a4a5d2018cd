name: land-moving-gusty
description: |
  Land on the robot while it drives straight at 1.5 m/s in a 5 m/s wind with turbulence and two
  1-cos gusts of 3 and 4 m/s: follow it from straight above, (0, 0, 3 m, 90 deg), approach
  p_a = (0, 0, 1.5 m, 0) and land, the robot still driving.
seed: 0
duration_s: 150
robot:
  segments:
    - {type: straight, speed_m_s: 1.5, distance_m: 180.0}
wind:
  speed_m_s: 5.0
  direction_deg: 30
  turbulence_std_m_s: 0.8
  turbulence_time_s: 2.0
  gusts:
    - {start_s: 20, duration_s: 3.0, peak_m_s: 3.0, direction_deg: 60}
    - {start_s: 34, duration_s: 4.0, peak_m_s: 4.0, direction_deg: 0}
# Stiffer horizontal PI than Table 2 (kp 0.4 /s, ki 0.01 per sample = 0.14 /s^2 at 14 Hz), as
# follow-circle and gusty: with Table 2 the UAV lags ~1 m while the robot accelerates and the
# pattern leaves the 3 m view (docs/evaluation.md, "Landing on a moving robot").
control:
  x: {kp_per_s: 1.0, ki_per_s2: 0.5}
  y: {kp_per_s: 1.0, ki_per_s2: 0.5}
timeline:
  - {label: take-off, at_s: 1.0, command: {type: takeoff, height_m: 3.0}}
  - {when: reached, delay_s: 1.0, command: {type: set_mode, mode: autonomous}}
  - {label: above, delay_s: 0.5, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 3.0, yaw_deg: 90}}
  - {label: robot, when: reached, delay_s: 1.0, action: start_robot}
  - {label: follow, delay_s: 10.0, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 1.5, yaw_deg: 0}}
  - {label: land, when: reached, delay_s: 1.0, command: land}
  - {label: landed, when: landed}
end: {when: landed, delay_s: 1.0}
