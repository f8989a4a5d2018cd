name: empty
description: |
  An empty world for the ground station: the UAV stands on the still robot and waits for commands.
seed: 0
duration_s: 86400
# No flight command on the timeline: take off, switch modes, go to set-points and land
# from the ground station (perch sim --scenario empty --ground-station).
control:
  x: {kp_per_s: 1.0, ki_per_s2: 0.5}
  y: {kp_per_s: 1.0, ki_per_s2: 0.5}
timeline:
  - {label: start, at_s: 0}
