# Layout "4belito" for a real mission file: 4belito.waypoints (from 4belito/uav-cyber-sim, see
# missions/SOURCES.md): take off to 10 m, fly 5 m north, land. A tree stands in the leg and a wall
# 1.5 m beyond the landing point, where the paper's literal end (22) overshoots; both with a 0.2 m
# safety margin. Local NED relative to the mission's home row (the take-off point on the ground).
frame: mission_home
margin_m: 0.2
obstacles:
  - name: tree
    prism:
      polygon_ne: [[2.9, 0.0], [2.78, 0.28], [2.5, 0.4], [2.22, 0.28], [2.1, 0.0], [2.22, -0.28], [2.5, -0.4], [2.78, -0.28]]
      down_range: [-14.0, 0.0]
  - name: wall_beyond
    box: {min_ned: [6.5, -4.0, -15.0], max_ned: [7.5, 4.0, 0.0]}
