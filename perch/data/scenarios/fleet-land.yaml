name: fleet-land
description: |
  Three UAVs land on three moving robots (issue 16): the robots drive side by side, 6 m
  apart, at 0.5 m/s; each UAV takes off from its robot to its altitude layer (2.5, 4.5, 6.5 m),
  follows it, then comes down to p_a = (0, 0, 1.5 m, 0) and lands, one after the other
  (landing order: the lowest layer first, docs/fleet.md), the robots still driving.
seed: 0
duration_s: 110
# The designed patterns are seen from 0.44 m (level, centred) and 0.65 m 8 cm off
# (perch.pattern_design.mission_heights_m): the mission heights for them.
mission: {marker_max_height_m: 8.0, marker_min_height_m: 0.45, final_gate_height_m: 0.7}
end: {when: landed, delay_s: 1.0}
fleet:
  - name: uav-1
    pattern: fleet-1.yaml
    robot:
      x_m: 0.0
      y_m: -6.0
      heading_rad: 0.0
      segments: [{type: straight, speed_m_s: 0.5, distance_m: 60.0}]
    timeline:
      - {label: take-off, at_s: 1.0, command: {type: takeoff, height_m: 2.5}}
      - {when: reached, delay_s: 1.0, command: {type: set_mode, mode: autonomous}}
      - {label: follow, delay_s: 0.5, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 2.5, yaw_deg: 0}}
      - {label: robot, at_s: 12.0, action: start_robot}
      - {label: p_a, at_s: 24.0, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 1.5, yaw_deg: 0}}
      - {label: land, when: reached, delay_s: 1.0, command: land}
      - {label: landed, when: landed}
  - name: uav-2
    pattern: fleet-2.yaml
    robot:
      x_m: 0.0
      y_m: 0.0
      heading_rad: 0.0
      segments: [{type: straight, speed_m_s: 0.5, distance_m: 60.0}]
    timeline:
      - {label: take-off, at_s: 1.0, command: {type: takeoff, height_m: 4.5}}
      - {when: reached, delay_s: 1.0, command: {type: set_mode, mode: autonomous}}
      - {label: follow, delay_s: 0.5, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 4.5, yaw_deg: 0}}
      - {label: robot, at_s: 12.0, action: start_robot}
      - {label: p_a, at_s: 36.0, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 1.5, yaw_deg: 0}}
      - {label: land, when: reached, delay_s: 1.0, command: land}
      - {label: landed, when: landed}
  - name: uav-3
    pattern: fleet-3.yaml
    robot:
      x_m: 0.0
      y_m: 6.0
      heading_rad: 0.0
      segments: [{type: straight, speed_m_s: 0.5, distance_m: 60.0}]
    timeline:
      - {label: take-off, at_s: 1.0, command: {type: takeoff, height_m: 6.5}}
      - {when: reached, delay_s: 1.0, command: {type: set_mode, mode: autonomous}}
      - {label: follow, delay_s: 0.5, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 6.5, yaw_deg: 0}}
      - {label: robot, at_s: 12.0, action: start_robot}
      - {label: p_a, at_s: 48.0, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 1.5, yaw_deg: 0}}
      - {label: land, when: reached, delay_s: 1.0, command: land}
      - {label: landed, when: landed}
