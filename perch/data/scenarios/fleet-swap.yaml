name: fleet-swap
description: |
  A UAV whose robot stops must not land on another robot passing underneath (issue 16):
  uav-1 follows its robot at 2.5 m; the robot stops after 8 m and uav-1 comes down and lands
  on it; robot 2, followed by uav-2 in the 4.5 m layer, drives past 0.7 m beside it
  while uav-1 waits at p_a = 1.5 m to land, through uav-1's view. uav-1 lands on its own
  robot, never taking robot 2's markers for its own.
seed: 0
duration_s: 70
# The designed patterns are seen from 0.44 m (level, centred) and 0.65 m 8 cm off
# (perch.pattern_design.mission_heights_m): the mission heights for them.
mission: {marker_max_height_m: 8.0, marker_min_height_m: 0.45, final_gate_height_m: 0.7}
fleet:
  - name: uav-1
    pattern: fleet-1.yaml
    robot:
      x_m: -8.0
      y_m: 0.0
      heading_rad: 0.0
      segments: [{type: straight, speed_m_s: 0.8, distance_m: 8.0}]
    timeline:
      - {label: take-off, at_s: 1.0, command: {type: takeoff, height_m: 2.5}}
      - {when: reached, delay_s: 1.0, command: {type: set_mode, mode: autonomous}}
      - {label: follow, delay_s: 0.5, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 2.5, yaw_deg: 0}}
      - {label: robot, at_s: 12.0, action: start_robot}
      - {label: stop, when: robot_done}
      - {label: p_a, delay_s: 1.0, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 1.5, yaw_deg: 0}}
      - {label: land, when: reached, delay_s: 1.0, command: land}
      - {label: landed, when: landed}
    end: {when: landed, delay_s: 1.0}
  - name: uav-2
    pattern: fleet-2.yaml
    robot:
      x_m: 0.7
      y_m: -18.0
      heading_rad: 1.5707963267948966
      segments: [{type: straight, speed_m_s: 1.0, distance_m: 36.0}]
    control:
      x: {kp_per_s: 1.0, ki_per_s2: 0.5}
      y: {kp_per_s: 1.0, ki_per_s2: 0.5}
    timeline:
      - {label: take-off, at_s: 1.0, command: {type: takeoff, height_m: 4.5}}
      - {when: reached, delay_s: 1.0, command: {type: set_mode, mode: autonomous}}
      - {label: follow, delay_s: 0.5, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 4.5, yaw_deg: 0}}
      - {label: robot, at_s: 12.0, action: start_robot}
      - {label: stop, when: robot_done}
    end: {when: robot_done, delay_s: 2.0}
    goal: {type: follow, max_error_m: 0.8}
