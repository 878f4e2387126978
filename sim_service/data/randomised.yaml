# The `randomised` protocol (this project's benchmark; `paper` never reads this file).
# Every episode draws, from its seed: the start pose (uniform in the layout's start region, heading
# uniform within +-heading_range_deg of the basin axis), a random spot and heading for every task
# target, look-alike and clutter object (uniform in the placement region; fixed objects keep
# their layout-file position), the Exp-3 distractors (near the instructed target, possibly on the
# approach), a lane and speed for each traffic vessel, and the current and wind. The episode is
# kept only if it is feasible (see `feasibility`), else it is drawn again from the next sub-stream
# of the same seed (at most `attempts` times). Units: metres, m/s, degrees CCW from east.

heading_range_deg: 90.0          # start heading: basin axis +- this
target_distance_m: [15.0, 75.0]  # each task target's centre from the start position
min_spacing_m: 3.0               # footprint to footprint, any two objects (traffic: swept area)
structure_clearance_m: 3.0       # footprint to any structure and to the water edge
candidate_gap_m: 1.0             # between stand-off regions of task targets and distractors
start_clearance_m: 8.0           # start position to any footprint, swept area or stand-off region
distractor_gap_m: [1.0, 30.0]    # Exp-3 distractor's stand-off region to the instructed target's
traffic_speed_mps: [0.6, 2.4]
disturbance:                     # drawn per episode by sim_service.dynamics from the episode seed
  current_mps: [0.05, 0.25]      # speed; direction uniform
  wind_mps: [2.0, 8.0]           # mean wind speed; direction uniform; drift = coeff * wind
  wind_drift_coeff: 0.03
  gust_std_mps: 0.05             # Ornstein-Uhlenbeck gust drift std at 10 m/s wind
  gust_time_constant_s: 5.0
feasibility:
  path_clearance_m: 1.2          # hull radius 0.8 m + 0.4 m margin
  path_window_m: 20.0            # search inside the start-target box grown by this
  max_path_m: 120.0              # 600 steps at 2.5 m/s sail 150 m
  sight_range_m: 60.0            # footprint distance at which the target still counts as in view
  sight_fov_deg: 70.0            # the camera's 80 deg less 5 deg a side, about the path direction
  sight_before_goal_m: 5.0       # the view must come at least this far (along the path) before the end
  sight_step_m: 2.0              # spacing of the path points tested
attempts: 40                     # world draws (start, traffic, targets) before giving up
rest_attempts: 4                 # draws of distractors, look-alikes and clutter per world
tries_per_object: 150            # position draws per object and lane

layouts:
  A:
    basin_axis_deg: 90.0
    start_region: [[-22, -10], [40, -10], [40, 8], [-22, 8]]
    placement_region: [[-28, 14], [46, 14], [46, 96], [-28, 96]]
    fixed: [gate_red_buoy, gate_green_buoy, grey_cargo_ship, blue_container_ship]
    traffic:
      black_tanker: {centre_region: [[2, 98], [24, 98], [24, 112], [2, 112]], length_m: [6.0, 20.0], tilt_deg: 6.0}
  B:
    basin_axis_deg: 90.0
    start_region: [[-24, -10], [38, -10], [38, 5], [-24, 5]]
    placement_region: [[-30, 10], [44, 10], [44, 94], [-30, 94]]
    fixed: [gate_red_buoy, grey_cargo_ship, blue_container_ship]
    traffic:
      black_tugboat: {centre_region: [[-10, 94], [30, 94], [30, 110], [-10, 110]], length_m: [10.0, 36.0], width_m: [0.0, 8.0]}
  C:
    basin_axis_deg: 90.0
    start_region: [[-24, -10], [38, -10], [38, 4], [-24, 4]]
    placement_region: [[-30, 10], [44, 10], [44, 94], [-30, 94]]
    fixed: [grey_cargo_ship, blue_container_ship, orange_tanker]
    traffic:
      white_patrol_traffic: {centre_region: [[-12, 98], [26, 98], [26, 112], [-12, 112]], length_m: [10.0, 36.0], width_m: [0.0, 8.0]}
  D:
    basin_axis_deg: 90.0
    start_region: [[-35, -10], [60, -10], [60, 10], [-35, 10]]
    placement_region: [[-43, 14], [68, 14], [68, 118], [-43, 118]]
    fixed: [gate_red_buoy, gate_green_buoy, grey_cargo_ship, black_tanker, blue_container_ship]
    traffic:
      orange_tugboat: {centre_region: [[-22, 122], [48, 122], [48, 146], [-22, 146]], length_m: [15.0, 60.0], width_m: [0.0, 8.0]}
