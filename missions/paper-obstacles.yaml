# Four convex obstacles for the paper's scenario (Section 4.2), in local NED (z down) around the
# home row of paper.waypoints. The paper does not give its obstacles; this is a first, reasoned
# design (the Monte Carlo tunes it). Waypoints, at 1 m height (D = -1):
#   w1 (1, 1)  ->  w2 (12.5, 1)  ->  w3 (12.5, 13)  ->  w4 (1, 13)     (N, E in metres)
#
# Numbers behind it (paper limits): lateral authority 1 m/s^2, v-bar = 3 m/s, so stopping takes
# 3 s and 4.5 m; beta = 1.5 m; lambda = 0.5 m. The guidance switches to w3 only 0.5 m before w2,
# still at ~3 m/s, so without avoidance (beta = 0) it overshoots each corner by up to ~4.5 m:
# about (14.5, 1.5) after 1 s, (16, 3) after 2 s at w2; (12, 15), (10.5, 16.5) at w3.
#  * corner_w2 (1 m beyond w2) and corner_w3 (1.5 m beyond w3) sit in that overshoot: with
#    beta = 0 the vehicle crosses their near face 0.5-0.75 s after the switch, in (almost) every run.
#    corner_w3 is 0.5 m further out than corner_w2 because the paper's slower attitude loop
#    (Kp = 20, Kd = 8) still overshoots w3 by ~1.4 m with avoidance on (measured: 4 of 20 runs
#    entered a box 1 m beyond w3).
#  * With beta = 1.5 an obstacle first seen at the corner would leave 1 m to stop from 3 m/s: the
#    hard rows (17) would be infeasible. So each corner's deceleration (20)-(21) must start several
#    metres early: wall_leg1 runs 1 m beside leg 1 from N = 8, so it is perceived from N ~ 6.9,
#    5.6 m before w2 (more than the 4.5 m needed to stop from 3 m/s); corner_w2 reaches along the
#    whole of leg 2, 1 m beside it, so the approach to w3 is decelerated all the way. Fig. 8's
#    decelerations at w2 and w3 are these two.
#  * Leg 3 runs 1.5 m (= beta) from corner_w3, so it is seen only while the vehicle is still east
#    of the leg after the turn; then leg 3 flies free and the last deceleration is the end of the
#    mission at w4 (22), as in the paper.
#  * Every leg and every waypoint stays >= 1 m clear of every obstacle, and for each leg every
#    perceived obstacle has a face with both of the leg's waypoints outside it (16)-(17):
#    wall_leg1: E >= 0; corner_w2: N <= 13.5 (and E >= 12 on leg 3); corner_w3: E <= 14.5.
#  * pillar stands inside the square, >= 4 m from every leg: never perceived, never reached; it
#    checks that obstacles beyond beta are ignored (14) and exercises the prism format.
# Heights: from the ground (D = 0) to 3 m (D = -3), above the flight level of 1 m.
# No safety margin, so that "inside" means inside the polytope itself (check --json's A p < b).
# Measured (mavguide-sitl montecarlo-paper, 100 runs per campaign, seed 0; see the README's Monte
# Carlo section): ArduCopter-like loop: beta = 0: 100/100 runs enter an obstacle (up to 1.02 m);
# beta = 1.5: 0/100, every run reaches w4, closest approach 0.68 m. The paper's Kp = 20, Kd = 8:
# beta = 0: 100/100; beta = 1.5: 1/100 grazes corner_w3 by 1.3 cm (w3 overshoot up to 1.51 m).
margin_m: 0.0
obstacles:
  - name: wall_leg1
    box: {min_ned: [8.0, -0.5, -3.0], max_ned: [13.0, 0.0, 0.0]}
  - name: corner_w2
    box: {min_ned: [13.5, -1.0, -3.0], max_ned: [16.0, 12.0, 0.0]}
  - name: corner_w3
    box: {min_ned: [9.0, 14.5, -3.0], max_ned: [14.0, 16.0, 0.0]}
  - name: pillar
    prism:
      polygon_ne: [[8.25, 7.0], [7.5, 8.3], [6.0, 8.3], [5.25, 7.0], [6.0, 5.7], [7.5, 5.7]]
      down_range: [-3.0, 0.0]
