name: paper
description: |
  The paper's simulated experiment (section 5.3, figure 12).
  Take off to 3.5 m, approach p_a,
  go to p_f over the robot's front, follow it around a 4 m circle, approach p_a again, land.
seed: 0
duration_s: 200
robot:
  x_m: 0.0
  y_m: 0.0
  heading_deg: 0
  segments:
    - {type: circle, speed_m_s: 0.5, radius_m: 4.0, laps: 1}
estimator: {rate_hz: 14, delay_s: 0.07, method: board}
# Control: the paper's Table 2 (perch's defaults) plus perch's target-motion feed-forward.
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
