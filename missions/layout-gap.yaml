# Layout "gap" for the paper's square (paper.waypoints): leg 2 threads a 1.6 m gap between two boxes
# (0.8 m each side), and leg 3 is a slalom: two boxes reach across it from alternate sides. Local
# NED relative to the mission's home row.
#   w1 (1, 1) -> w2 (12.5, 1) -> w3 (12.5, 13) -> w4 (1, 13), at D = -1.
frame: mission_home
margin_m: 0.0
obstacles:
  - name: gap_west
    box: {min_ned: [9.0, 6.0, -3.0], max_ned: [11.7, 7.0, 0.0]}
  - name: gap_east
    box: {min_ned: [13.3, 6.0, -3.0], max_ned: [16.0, 7.0, 0.0]}
  - name: slalom_1
    box: {min_ned: [9.0, 12.5, -3.0], max_ned: [10.0, 16.0, 0.0]}
  - name: slalom_2
    box: {min_ned: [5.0, 10.0, -3.0], max_ned: [6.0, 13.5, 0.0]}
