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
timeline:
  - {label: auto, at_s: 0.2, command: {type: set_mode, mode: autonomous}}
  - {label: p, delay_s: 0.1, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 1.0, yaw_deg: 0}}
  - {label: land, when: reached, command: land}
  - {label: landed, when: landed}
end: {when: landed, delay_s: 0.5}
