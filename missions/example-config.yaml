# mavguide service configuration (mavguide run --config FILE). Paths are relative to this file.
# Installed as /etc/mavguide/config.yaml by the systemd unit (see docs/deployment.md).

link:
  # pymavlink connection string: a serial device ("/dev/ttyAMA0" with baud), "udpout:HOST:PORT",
  # "udpin:127.0.0.1:PORT", "tcp:HOST:PORT". Listening on 0.0.0.0 is refused (allow_all_interfaces).
  # udpout: only datagrams from HOST:PORT are read; udpin: only addresses that sent a valid message
  # of the vehicle get answers.
  connection: udpout:127.0.0.1:14550
  baud: 921600
  system_id: 1            # our system id (a companion usually shares the vehicle's)
  component_id: 191       # MAV_COMP_ID_ONBOARD_COMPUTER
  target_system: 1        # the vehicle; messages from any other system are ignored
  # target_component: 1     # the autopilot's component id
  heartbeat_timeout_s: 3.0  # nothing at all heard from the vehicle this long = link lost
  # allow_all_interfaces: false  # true: allow udpin:0.0.0.0:PORT (listening on every interface)
  # time_scale: 1.0          # a SITL's speed-up (vehicle seconds per wall second)
  # MAVLink 2 signing (the same key as the vehicle's: 32 raw bytes or 64 hex digits; chmod 600, a file
  # the group or others may read is refused). Everything we send is signed.
  # signing_key_file: /etc/mavguide/signing.key
  # require_signed: true     # default with a key: only correctly signed vehicle messages are used

mission:
  source: file                  # file: the files below. vehicle: download the mission and fence the
                                # vehicle holds (uploaded from a ground station) before taking control
  file: paper.waypoints         # Mission Planner .waypoints or QGroundControl .plan (its geofence too)
  obstacles: paper-obstacles.yaml
  # fence: fence.waypoints      # inclusion fence = position box; exclusions = obstacles (lat/lon;
  #                             # their height is the position box's, in the EKF origin's NED)
  box_margin_m: 5.0             # position box = mission bounding box + this margin (sides and top)
  # max_speed_mps: 3.0          # cap on the mission's speeds
  min_height_m: 0.5             # the box's bottom above the ground under the mission: only the
                                # take-off (and a LAND/RTL hand-over) fly lower
  max_home_distance_m: 100.0    # a home row farther than this from the vehicle's home is refused
  predict: true                 # fly the plan on the design model first (as mavguide check does);
                                # a predicted entry into an obstacle or its margin refuses the flight
  vehicle_poll_s: 3.0           # source: vehicle, waiting for the pilot: look for a new upload this
                                # often and plan it (never in flight)

guidance:                 # a GuidanceConfig: defaults are the paper's Table 2 (mavguide check --config
                          # FILE checks this section with the mission)
  profile: recommended    # paper: the paper's method and limits exactly (its default). recommended:
                          # every setting below it lists, where this file does not set it itself
                          # (docs/guidance.md, "The recommended profile"):
  # limits: vehicle                 # config: the thrust box as given. vehicle: from ANGLE_MAX (or
  #                                 # tilt_max_deg) and the hover throttle (±4 N per axis at 30 deg, 1 kg)
  # perception_mode: braking        # fixed: beta only. braking: also the stopping distance + margin
  # perception_margin_m: 0.5        # added to the stopping distance (m)
  # response_lag_s: 0.25            # the vehicle's response lag (s): braking, approach, prediction
  #                                 # (paper profile: 0.15, fitted to the real ArduCopter's flight)
  # delay_compensation: false       # fly from the state predicted for when the command acts: the
  #                                 # link's round trip (TIMESYNC) + input_delay_s (docs/guidance.md)
  # input_delay_s: 0.0              # the vehicle's own delay from receiving a command to acting (s)
  # brake_fraction: 0.5             # share of the lateral bound the braking rules count on
  # approach: decelerate            # paper: v-bar up to each waypoint. decelerate: slow into each
  #                                 # waypoint to keep the overshoot within overshoot_max_m, stop at the last
  # overshoot_max_m: null           # null: each waypoint's lambda
  # detours: true                   # waypoints around obstacles that block a leg or have no face (16)-(17)
  # detour_clearance_m: 0.5         # clearance a leg keeps from each obstacle, beyond its margin (m)
  # detour_over_top: false          # detours may climb over an obstacle when shorter
  horizon_n: 20           # prediction horizon N (steps)
  sample_time_s: 0.1      # sample time T (s); the position stream is requested at this period
  speed_mps: 3.0          # reference speed v-bar (the mission's DO_CHANGE_SPEED overrides it)
  radius_m: 0.5           # waypoint detection radius lambda (24), m
  perception_m: 1.5       # obstacle perception radius beta (14), m; 0 = avoidance off
  # rho: 5.0                        # weight of ||dU||^2 in the cost (35)
  # f_min_ned: [-1.0, -1.0, -20.0]  # thrust box (5), N, NED (z down: -20 = 20 N up)
  # f_max_ned: [1.0, 1.0, -2.0]
  # thrust_min_n: null              # outgoing F-bar limits; null: from the thrust box (2 N, 20 N)
  # thrust_max_n: null
  # tilt_max_deg: null              # outgoing tilt limit; null: from the thrust box
  # yaw_deg: 0.0                    # heading held (0 = North)
  # gravity_mps2: 9.81
  # mass_kg / hover_throttle: taken from the vehicle section (and MOT_THST_HOVER)
  # r_min_ned / r_max_ned (position box (3)): replaced by the mission box (mission.box_margin_m) or fence
  # slack_penalty: 1.0e4            # exact-penalty weight of the softened position/obstacle rows, per m
  # qp_max_iter: 100                # PIQP iteration limit; beyond it the step brakes
  # qp_solver: auto                 # the coupled N-E QP: auto = DAQP when installed (pip install
  #                                 # 'mavguide[fast]'), PIQP without it or when DAQP fails; piqp = PIQP
  # position_jump_m: 0.5            # a sample this far off T x its mean velocity is a position jump
  #                                 # (EKF reset, GPS glitch), not a velocity; null: off
  # reference_mode: paper           # paper: (20) literally (the paper default; recommended:
  #                                 # hold_at_waypoint). hold_at_waypoint: the
  #                                 # decelerated reference stops at the waypoint; flies better near
  #                                 # obstacles (the literal (20) can stall ~1 m short of a waypoint
  #                                 # when slow near an obstacle): set it when flying near obstacles

vehicle:
  autopilot: auto         # auto: from the HEARTBEAT (3 ArduPilot, 12 PX4) | ardupilot | px4 (docs/px4.md)
  mass_kg: 1.0
  # hover_throttle: 0.39        # default: read MOT_THST_HOVER from the vehicle
  # angle_max_deg: 30       # lean-angle limit; default: read ANGLE_MAX (or 4.7's ATC_ANGLE_MAX). No
  #                         # tilt beyond it is commanded (a warning says when the thrust box implies more)
  angle_boost: auto       # the vehicle divides our thrust by cos(tilt) (ATC_ANGLE_BOOST): auto reads
                          # the parameter, on / off force it; when on, thrust is sent x cos(tilt)
  # set_origin: "47.3977419, 8.5455938, 488.0"  # GPS-denied: a vehicle with no EKF origin gets this one
  #                         # (SET_GPS_GLOBAL_ORIGIN), so lat/lon missions, obstacles and fences work;
  #                         # default: none (a vehicle without an origin flies local-NED missions only)
  # set_home: false         # with set_origin: also set home there (MAV_CMD_DO_SET_HOME) if it has none

behaviour:
  mode: GUIDED_NOGPS      # or GUIDED
  arm: auto               # auto: switch mode and arm ourselves (only a disarmed vehicle); pilot: wait
  end: mission            # mission (what the file says) | hover | land | rtl
  set_guid_options: false # true: set GUID_OPTIONS bit 3 (thrust as thrust) if it is not set
  resume: false           # resume commanding when the pilot selects guided mode again
  # exit_when_hovering_s: 2 # exit 0 after hovering this long at the last waypoint (demo, tests)

takeoff:                  # from the ground: a bounded climb straight up to the first waypoint's height
                          # (or NAV_TAKEOFF's), level, thrust from the climb rate only (no memory that
                          # could wind up during the arming delay and spool-up), then the MPC
  climb_mps: 1.0          # climb rate asked; it slows down (1 m/s^2) before the target height
  # handover_height_m: 0.9  # the MPC takes over this high; default 0.1 m below the target height
  timeout_s: 15           # not airborne this many vehicle seconds after the start -> failsafe

failsafe:
  mode: LAND              # LAND, or LOITER / BRAKE / RTL with GPS
  stale_position_s: 0.5   # no LOCAL_POSITION_NED for this long -> failsafe mode
  max_solver_failures: 10 # consecutive braking fallbacks -> failsafe mode

log:
  directory: /var/log/mavguide   # one folder per flight: flight.csv, flight.npz, mavlink.tlog
  tlog: true

telemetry:                # NAMED_VALUE_FLOAT to the ground station while commanding (docs/service.md)
  enabled: true
  rate_hz: 2.0            # per second of vehicle time
  # names: {wp_dist: DIST}  # rename: waypoint, wp_dist, clearance, avoiding, solve_ms, status, phase
