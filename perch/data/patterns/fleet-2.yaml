# perch pattern --design 3: pattern 2 of 3 (fleet-1.yaml, fleet-2.yaml, fleet-3.yaml)
# 0.5 to 8 m on a 0.5 x 0.56 m platform; ids disjoint from the others', any two at least 6 bits apart
dictionary: DICT_4X4_1000
markers:
- id: 979
  side_m: 0.3092
  x_m: 0.0
  y_m: 0.11535
- id: 4
  side_m: 0.1976
  x_m: 0.0558
  y_m: -0.17115
- id: 5
  side_m: 0.086
  x_m: -0.1116
  y_m: -0.11535
- id: 7
  side_m: 0.086
  x_m: -0.1116
  y_m: -0.22695
