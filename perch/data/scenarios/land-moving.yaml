name: land-moving
description: |
  Land on the robot while it drives straight at 1 m/s: take off from it to 3 m, follow it from
  the paper's p_f = (0, 0.5 m, 3 m, 90 deg), approach p_a = (0, 0, 1.5 m, 0) and land, the robot
  still driving.
seed: 0
duration_s: 150
robot:
  segments:
    - {type: straight, speed_m_s: 1.0, distance_m: 120.0}
# Control: the paper's Table 2 (perch's defaults) plus perch's target-motion feed-forward;
# the landing flies the mission's landing gains (land_kp_xy_per_s, land_ki_xy_per_s2, land_kd_xy).
timeline:
  - {label: take-off, at_s: 1.0, command: {type: takeoff, height_m: 3.0}}
  - {when: reached, delay_s: 1.0, command: {type: set_mode, mode: autonomous}}
  - {label: p_f, delay_s: 0.5, command: {type: goto, x_m: 0.0, y_m: 0.5, z_m: 3.0, yaw_deg: 90}}
  - {label: robot, when: reached, delay_s: 1.0, action: start_robot}
  - {label: follow, delay_s: 8.0, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 1.5, yaw_deg: 0}}
  - {label: land, when: reached, delay_s: 1.0, command: land}
  - {label: landed, when: landed}
end: {when: landed, delay_s: 1.0}
