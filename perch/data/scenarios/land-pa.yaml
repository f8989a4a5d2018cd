name: land-pa
description: |
  Land on the stopped robot the paper's way (section 5.3): from 2 m off-centre, approach
  p_a = (0, 0, 1.5 m, 0), then land; 2 m/s breeze. The base of the landing campaign.
seed: 0
duration_s: 60
vehicle:
  airborne: true
  height_m: 2.0
  offset_x_m: 0.45
  offset_y_m: -0.35
  yaw_deg: 20
wind:
  speed_m_s: 2.0
  direction_deg: 45
  turbulence_std_m_s: 0.3
  turbulence_time_s: 2.0
estimator: {rate_hz: 14, delay_s: 0.07, method: board}
# Control: the paper's Table 2 (perch's defaults) plus perch's target-motion feed-forward.
timeline:
  - {label: auto, at_s: 0.5, command: {type: set_mode, mode: autonomous}}
  - {label: p_a, delay_s: 1.0, command: {type: goto, x_m: 0.0, y_m: 0.0, z_m: 1.5, yaw_deg: 0}}
  - {label: land, when: reached, delay_s: 1.0, command: land}
  - {label: landed, when: landed}
end: {when: landed, delay_s: 1.0}
