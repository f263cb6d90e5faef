# Layout "corners" for the paper's square (paper.waypoints): two boxes about 1 m beyond the corners
# w2 and w3, in the overshoot of a vehicle arriving at 3 m/s, and nothing beside the legs before
# them. Local NED relative to the mission's home row (as paper-obstacles.yaml).
#   w1 (1, 1) -> w2 (12.5, 1) -> w3 (12.5, 13) -> w4 (1, 13), at D = -1.
# With the paper's method (beta = 1.5 m, ±1 N) every run collides: the boxes are perceived 1 m
# ahead, while the stop from 3 m/s needs 4.5 m (issue 10; docs/guidance.md, "Beyond the paper").
frame: mission_home
margin_m: 0.0
obstacles:
  - name: beyond_w2
    box: {min_ned: [13.5, -1.0, -3.0], max_ned: [15.5, 3.0, 0.0]}
  - name: beyond_w3
    box: {min_ned: [10.5, 14.0, -3.0], max_ned: [14.5, 16.0, 0.0]}
