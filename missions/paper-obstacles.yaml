# Four convex obstacles for the paper's scenario (Section 4.2), in local NED (z down) relative to the
# home row of paper.waypoints (frame: mission_home below): N = E = 0 is the home row's position and
# D = 0 its altitude, the ground there. mavguide moves them into the EKF origin's NED once, with the
# waypoints: on a real ArduCopter the origin is set at GPS lock about 0.7 m from home, and obstacles
# that stayed put in local NED while the waypoints moved ran leg 1 at 0.33 m from wall_leg1 instead
# of 1 m. The paper does not give its obstacles; this design is explained in
# docs/montecarlo.md. Waypoints, at 1 m height (D = -1):
#   w1 (1, 1)  ->  w2 (12.5, 1)  ->  w3 (12.5, 13)  ->  w4 (1, 13)     (N, E in metres)
#
# Numbers behind it (paper limits): lateral authority 1 N / 1 kg = 1 m/s^2 as commanded, but only
# 2.09 / 3.13 = 0.67 m/s^2 for the weakest drawn rotors (k_f of Table 1) when the guidance scales
# throttle with the nominal hover throttle, as over MAVLink (MOT_THST_HOVER); so stopping from
# v-bar = 3 m/s takes 4.5 m (6.7 m for the weakest vehicle). beta = 1.5 m, lambda = 0.5 m.
#  * Without avoidance (beta = 0) the guidance switches 0.5 m before a corner, still at 3 m/s, and
#    overshoots it by several metres: corner_w2 (1.8 m beyond w2) and corner_w3 (1.9 m beyond w3)
#    sit in those overshoots (measured: every run enters corner_w2, 4 in 5 also corner_w3).
#  * With beta = 1.5 an obstacle first seen at the corner would leave no room to stop, so each
#    corner's decelerated reference (20)-(21) must start well before it:
#    - wall_leg1 runs 1 m beside leg 1 from N = 6.2: perceived from N = 6.2 - sqrt(1.5^2 - 1^2)
#      = 5.08, 7.4 m before w2 (more than 6.7 m); the reference then brakes at
#      a = -3^2 / (2 x 7.4) = -0.61 m/s^2, within even the weakest vehicle's 0.67 m/s^2.
#    - corner_w2's near face is slanted: 1.77 m from leg 2 at w2 (E = 1), out of the way of the
#      overshoot of w2 with avoidance on (measured: up to 1.1 m with the ArduCopter-like attitude
#      loop, 1.5 m with the paper's gains), closing to 1.10 m at E = 12: leg 2
#      perceives it from E = 5.45, 7.5 m before w3 (a = -0.60 m/s^2).
#    Fig. 8's decelerations at w2 and w3 are these two; the third, at w4, is the end (22).
#  * corner_w3 is 1.9 m from leg 3: never perceived there, leg 3 flies free.
#  * Every leg and waypoint stays >= 1 m clear of every obstacle, and for each leg every perceived
#    obstacle has a face with both of the leg's waypoints outside it (16)-(17): wall_leg1: E >= 0;
#    corner_w2: its slanted face on leg 2, E >= 12 on leg 3; corner_w3: E <= 14.9.
#  * pillar stands inside the square, >= 4 m from every leg: never perceived, never reached; it
#    checks that obstacles beyond beta are ignored (14) and exercises the prism format.
# Heights: from the ground at the home row (D = 0) to 3 m above it (D = -3), above the flight level of 1 m.
# No safety margin, so that "inside" means inside the polytope itself (check --json's A p < b).
# Measured (mavguide-sitl montecarlo-paper, 100 runs per campaign, seed 0): see docs/montecarlo.md.
frame: mission_home
margin_m: 0.0
obstacles:
  - name: wall_leg1
    box: {min_ned: [6.2, -0.5, -3.0], max_ned: [13.0, 0.0, 0.0]}
  - name: corner_w2
    prism:
      polygon_ne: [[14.4, -1.0], [17.0, -1.0], [17.0, 12.0], [13.6, 12.0]]
      down_range: [-3.0, 0.0]
  - name: corner_w3
    box: {min_ned: [9.0, 14.9, -3.0], max_ned: [14.0, 16.5, 0.0]}
  - name: pillar
    prism:
      polygon_ne: [[8.25, 7.0], [7.5, 8.3], [6.0, 8.3], [5.25, 7.0], [6.0, 5.7], [7.5, 5.7]]
      down_range: [-3.0, 0.0]
