name: smoke
description: |
  A few seconds for CI: start hovering 1.2 m above the still robot, off-centre, and land.
seed: 0
duration_s: 30
vehicle:
  airborne: true
  height_m: 1.2
  offset_x_m: 0.15
  offset_y_m: -0.1
  yaw_deg: 10
reach: {xy_m: 0.1, z_m: 0.1, yaw_deg: 5, dwell_s: 0.3}
# Horizontal PI gains above Table 2's (kp 0.4 /s, ki 0.01 per sample = 0.14 /s^2 at 14 Hz):
# with those the UAV lags ~0.9 m behind the robot when it starts, RMS 0.25 m over the
# circle, and loses the pattern for 2.4 s when it stops (docs/simulator.md, "Tuning").
control:
  x: {kp_per_s: 1.0, ki_per_s2: 0.5}
  y: {kp_per_s: 1.0, ki_per_s2: 0.5}
timeline:
  - {label: auto, at_s: 0.2, command: {type: set_mode, mode: autonomous}}
  - {label: p, delay_s: 0.1, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 1.0, yaw_deg: 0}}
  - {label: land, when: reached, command: land}
  - {label: landed, when: landed}
end: {when: landed, delay_s: 0.5}
