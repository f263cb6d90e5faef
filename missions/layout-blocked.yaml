# Layout "blocked" for the paper's square (paper.waypoints): a box straight across leg 1 and one
# straight across leg 3. The paper's method cannot fly it (check refuses a leg through an obstacle,
# and in flight no face has both waypoints outside (16)-(17)); the recommended profile flies detour
# waypoints around them (mavguide.planning.detour). Local NED relative to the mission's home row.
#   w1 (1, 1) -> w2 (12.5, 1) -> w3 (12.5, 13) -> w4 (1, 13), at D = -1.
frame: mission_home
margin_m: 0.0
obstacles:
  - name: across_leg1
    box: {min_ned: [5.0, -1.0, -3.0], max_ned: [7.0, 3.0, 0.0]}
  - name: across_leg3
    box: {min_ned: [5.0, 11.0, -3.0], max_ned: [7.0, 15.0, 0.0]}
