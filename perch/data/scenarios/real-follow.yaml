name: real-follow
description: |
  The paper's real-world following test (section 5.4, figure 15) in the simulator, 2 m/s wind.
  From 3.5 m over the robot descend to p = (0, 0, 2 m, 0); the robot drives forward and turns
  left four times around a block back to its start while the UAV follows.
seed: 0
duration_s: 150
vehicle:
  airborne: true
  height_m: 3.5
  offset_x_m: 0.2
  offset_y_m: 0.1
  yaw_deg: 40
robot:
  segments:
    - {type: straight, speed_m_s: 0.6, distance_m: 8.0}
    - {type: arc, speed_m_s: 0.5, radius_m: 1.5, angle_rad: 1.5707963}
    - {type: straight, speed_m_s: 0.6, distance_m: 5.0}
    - {type: arc, speed_m_s: 0.5, radius_m: 1.5, angle_rad: 1.5707963}
    - {type: straight, speed_m_s: 0.6, distance_m: 8.0}
    - {type: arc, speed_m_s: 0.5, radius_m: 1.5, angle_rad: 1.5707963}
    - {type: straight, speed_m_s: 0.6, distance_m: 5.0}
    - {type: arc, speed_m_s: 0.5, radius_m: 1.5, angle_rad: 1.5707963}
wind:
  speed_m_s: 2.0
  direction_deg: 120
  turbulence_std_m_s: 0.3
  turbulence_time_s: 2.0
estimator: {rate_hz: 14, delay_s: 0.07, method: board}
# Control: the paper's Table 2 (perch's defaults) plus perch's target-motion feed-forward.
timeline:
  - {label: auto, at_s: 0.5, command: {type: set_mode, mode: autonomous}}
  - {label: a, delay_s: 1.0, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 2.0, yaw_deg: 0}}
  - {label: b, when: reached, delay_s: 3.0, action: start_robot}
  - {label: stop, when: robot_done}
end: {when: robot_done, delay_s: 3.0}
