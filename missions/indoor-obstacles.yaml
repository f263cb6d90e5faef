# An indoor flight without GPS (issue 11): missions/indoor.waypoints flies a 4 m square at 1.2 m
# height and 1 m/s in MAV_FRAME_LOCAL_NED (frame 1) items, metres from the EKF origin, which an
# external-navigation EKF (motion capture, visual odometry) puts where it started. These obstacles
# are in that same frame (frame: ekf_origin), so nothing here needs a latitude or longitude:
# `mavguide run` flies them on a vehicle that has no EKF origin at all.
#   w1 (0, 0) -> w2 (4, 0) -> w3 (4, 4) -> w4 (0, 4), D = -1.2     (N, E in metres)
# * column: a pillar 0.8 m west of leg 1, half way along it (perceived from leg 1 at beta = 1.5 m;
#   its east face E <= -0.8 has both of leg 1's waypoints outside it, rule (16)-(17)).
# * table: a low box inside the square, under the flight level (its top 0.9 m below the legs).
frame: ekf_origin
margin_m: 0.0
obstacles:
  - name: column
    box: {min_ned: [1.6, -1.4, -3.0], max_ned: [2.4, -0.8, 0.0]}
  - name: table
    box: {min_ned: [1.5, 1.5, -0.3], max_ned: [2.5, 2.5, 0.0]}
