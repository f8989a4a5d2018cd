name: gusty
description: |
  The paper scenario in a 5 m/s wind with turbulence and three 1-cos gusts of 3 to 4 m/s.
seed: 0
duration_s: 220
robot:
  segments:
    - {type: circle, speed_m_s: 0.5, radius_m: 4.0, laps: 1}
wind:
  speed_m_s: 5.0
  direction_deg: 30
  turbulence_std_m_s: 0.8
  turbulence_time_s: 2.0
  gusts:
    - {start_s: 30, duration_s: 3.0, peak_m_s: 3.0, direction_deg: 60}
    - {start_s: 55, duration_s: 4.0, peak_m_s: 4.0, direction_deg: 0}
    - {start_s: 80, duration_s: 3.0, peak_m_s: 3.5, direction_deg: 120}
# Stiffer horizontal PI than Table 2 (kp 0.4 /s, ki 0.01 per sample = 0.14 /s^2 at 14 Hz):
# with the target feed-forward Table 2 follows the 1 m/s robot at 0.18 to 0.20 m RMS, these
# gains at 0.12 to 0.13 m, and hold better in the wind (docs/simulator.md, "Tuning").
control:
  x: {kp_per_s: 1.0, ki_per_s2: 0.5}
  y: {kp_per_s: 1.0, ki_per_s2: 0.5}
timeline:
  - {label: a, at_s: 1.0, command: {type: takeoff, height_m: 3.5}}
  - {label: b, when: reached, delay_s: 1.0, command: {type: set_mode, mode: autonomous}}
  - {delay_s: 0.5, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 1.5, yaw_deg: 0}}
  - {label: c, when: reached, delay_s: 2.0, command: {type: goto, x_m: 0.0, y_m: 0.5, z_m: 3.0, yaw_deg: 90}}
  - {label: d, when: reached, delay_s: 2.0, action: start_robot}
  - {label: e, when: robot_done}
  - {label: f, delay_s: 3.0, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 1.5, yaw_deg: 0}}
  - {label: g, when: reached, delay_s: 2.0, command: land}
  - {label: h, when: landed}
end: {when: landed, delay_s: 1.0}
