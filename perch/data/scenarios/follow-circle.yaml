name: follow-circle
description: |
  Follow the robot around one 4 m circle at 1 m/s from (0, 0, 3 m, 90 deg) above it, then land.
seed: 0
duration_s: 150
robot:
  segments:
    - {type: circle, speed_m_s: 1.0, radius_m: 4.0, laps: 1}
# Stiffer horizontal PI than Table 2 (kp 0.4 /s, ki 0.01 per sample = 0.14 /s^2 at 14 Hz):
# with the target feed-forward Table 2 follows the 1 m/s robot at 0.18 to 0.20 m RMS, these
# gains at 0.12 to 0.13 m, and hold better in the wind (docs/simulator.md, "Tuning").
control:
  x: {kp_per_s: 1.0, ki_per_s2: 0.5}
  y: {kp_per_s: 1.0, ki_per_s2: 0.5}
# Followed from straight above the pattern: from the paper's p_f (0.5 m ahead of the
# pattern) the pattern leaves the view when the robot stops from 1 m/s (docs/simulator.md).
timeline:
  - {label: take-off, at_s: 1.0, command: {type: takeoff, height_m: 3.0}}
  - {when: reached, delay_s: 1.0, command: {type: set_mode, mode: autonomous}}
  - {label: follow, delay_s: 0.5, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 3.0, yaw_deg: 90}}
  - {label: robot, when: reached, delay_s: 2.0, action: start_robot}
  - {label: stop, when: robot_done}
  - {label: p_a, delay_s: 3.0, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 1.5, yaw_deg: 0}}
  - {label: land, when: reached, delay_s: 1.0, command: land}
  - {label: landed, when: landed}
end: {when: landed, delay_s: 1.0}
