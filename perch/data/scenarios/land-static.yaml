name: land-static
description: |
  Take off from the still robot to 3 m, approach p_a = (0, 0, 1.5 m, 0) and land.
seed: 0
duration_s: 90
timeline:
  - {label: take-off, at_s: 1.0, command: {type: takeoff, height_m: 3.0}}
  - {when: reached, delay_s: 1.0, command: {type: set_mode, mode: autonomous}}
  - {label: p_a, delay_s: 0.5, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 1.5, yaw_deg: 0}}
  - {label: land, when: reached, delay_s: 1.0, command: land}
  - {label: landed, when: landed}
end: {when: landed, delay_s: 1.0}
