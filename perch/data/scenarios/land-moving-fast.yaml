name: land-moving-fast
description: |
  Land on the robot while it drives straight at 2 m/s (a Jackal's top speed), accelerating from
  rest at 1 m/s^2: take off from it to 3 m, follow it from the paper's p_f = (0, 0.5 m, 3 m,
  90 deg), approach p_a = (0, 0, 1.5 m, 0) and land, the robot still driving.
seed: 0
duration_s: 150
robot:
  config: {accel_max_m_s2: 1.0}
  segments:
    - {type: straight, speed_m_s: 2.0, distance_m: 240.0}
# Control: the paper's Table 2 (perch's defaults) plus perch's target-motion feed-forward;
# the set-point is the robot's velocity plus a bounded correction, so it can exceed 2 m/s.
timeline:
  - {label: take-off, at_s: 1.0, command: {type: takeoff, height_m: 3.0}}
  - {when: reached, delay_s: 1.0, command: {type: set_mode, mode: autonomous}}
  - {label: p_f, delay_s: 0.5, command: {type: goto, x_m: 0.0, y_m: 0.5, z_m: 3.0, yaw_deg: 90}}
  - {label: robot, when: reached, delay_s: 1.0, action: start_robot}
  - {label: follow, delay_s: 10.0, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 1.5, yaw_deg: 0}}
  - {label: land, when: reached, delay_s: 1.0, command: land}
  - {label: landed, when: landed}
end: {when: landed, delay_s: 1.0}
