name: fleet-follow
description: |
  Three UAVs follow three robots driving crossing paths (issue 16): each takes off from its
  robot to its own altitude layer (2.5, 4.5 and 6.5 m: 2 m apart, docs/fleet.md) and follows
  it from straight above; the robots cross near the origin, under the other UAVs'
  cameras, and no UAV takes another robot's markers for its own.
seed: 0
duration_s: 75
# The designed patterns are seen from 0.44 m (level, centred) and 0.65 m 8 cm off
# (perch.pattern_design.mission_heights_m): the mission heights for them.
mission: {marker_max_height_m: 8.0, marker_min_height_m: 0.45, final_gate_height_m: 0.7}
control:
  x: {kp_per_s: 1.0, ki_per_s2: 0.5}
  y: {kp_per_s: 1.0, ki_per_s2: 0.5}
goal: {type: follow, max_error_m: 0.6}
fleet:
  - name: uav-1
    pattern: fleet-1.yaml
    robot:
      x_m: -16.0
      y_m: 0.0
      heading_rad: 0.0
      segments: [{type: straight, speed_m_s: 0.8, distance_m: 32.0}]
    timeline:
      - {label: take-off, at_s: 1.0, command: {type: takeoff, height_m: 2.5}}
      - {when: reached, delay_s: 1.0, command: {type: set_mode, mode: autonomous}}
      - {label: follow, delay_s: 0.5, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 2.5, yaw_deg: 0}}
      - {label: robot, at_s: 12.0, action: start_robot}
      - {label: stop, when: robot_done}
    end: {when: robot_done, delay_s: 2.0}
  - name: uav-2
    pattern: fleet-2.yaml
    robot:
      x_m: 0.0
      y_m: -18.0
      heading_rad: 1.5707963267948966
      segments: [{type: straight, speed_m_s: 0.8, distance_m: 34.0}]
    timeline:
      - {label: take-off, at_s: 1.0, command: {type: takeoff, height_m: 4.5}}
      - {when: reached, delay_s: 1.0, command: {type: set_mode, mode: autonomous}}
      - {label: follow, delay_s: 0.5, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 4.5, yaw_deg: 0}}
      - {label: robot, at_s: 12.0, action: start_robot}
      - {label: stop, when: robot_done}
    end: {when: robot_done, delay_s: 2.0}
  - name: uav-3
    pattern: fleet-3.yaml
    robot:
      x_m: 12.0
      y_m: 12.0
      heading_rad: -2.356194490192345
      segments: [{type: straight, speed_m_s: 0.8, distance_m: 34.0}]
    timeline:
      - {label: take-off, at_s: 1.0, command: {type: takeoff, height_m: 6.5}}
      - {when: reached, delay_s: 1.0, command: {type: set_mode, mode: autonomous}}
      - {label: follow, delay_s: 0.5, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 6.5, yaw_deg: 0}}
      - {label: robot, at_s: 12.0, action: start_robot}
      - {label: stop, when: robot_done}
    end: {when: robot_done, delay_s: 2.0}
