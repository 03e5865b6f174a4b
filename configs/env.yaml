# TrolleyQueue-v0 defaults (units in trolley_env/config.py). Copy and edit; unknown keys are errors.
control_hz: 10
robot:
  length: 0.6
  width: 0.5
  mass: 40.0
  drive_force_max: 250.0
  track_width: 0.44
  lateral_grip: 0.8
  speed_gain: 8.0
  speed_integral_gain: 8.0
  lateral_gain: 60.0
trolley:
  length: 0.79
  width: 0.56
  mass: 15.0
  rolling_resistance: 0.02
  rolling_speed_eps: 0.02
coupling:
  free_play: 0.01
  stiffness: 40000.0
  damping: 400.0
  holding_force: 180.0
limits:
  v_max: 0.6
  w_max: 1.0
physics:
  rate_hz: 120
  solver_iterations: 10
  gravity: 9.81
  broadphase: auto      # simple for worlds of few static bodies, else dbvt: the same results
termination:
  distance_tolerance: 0.05
  angle_limit_deg: 60.0
  time_limit_s: null
reward:                 # why each weight is what it is: docs/environment.md, "Reward"
  progress: 1.0         # 1 per step at full speed along the path
  tracking: 0.05        # 1/m^2: 1 m off the path costs 5% of full-speed progress
  heading: 0.05         # 1/rad^2
  formation: 0.2        # on (L_err / 5 cm)^2 + mean (phi / 60 deg)^2
  effort: 0.01
  success: 50.0
  failure: 20.0
observation:
  lookahead_points: 5
  lookahead_spacing: 0.5
  velocity_source: truth
  velocity_filter_tau_s: 0.05
  clearance: false                # the map's clearance at 11 probes around the footprint (m, capped at 2)
start:
  position_noise: 0.05
  yaw_noise_deg: 2.0
cost:
  safe_angle_deg: 50.0
  safe_distance: 0.03
planner:
  grid_resolution: 0.05
  heuristic_resolution: 0.25
  cell_size: 0.3
  yaw_bins: 72
  steer_deg: 40.0
  steer_samples: 5
  step_length: 0.6
  margin: 0.15
  waypoint_spacing: 0.1
  rs_expansion_every: 5
  forward_only: true
  max_expansions: 10000
  smoothing_iterations: 50
  heuristic_weight: 1.5
  turn_cost: 0.2
  reverse_cost: 1.0
  switch_cost: 2.0
render:
  width: 480
  height: 360
  margin: 0.5
  follow_span: 8.0
randomization:          # an imperfect world: configs/randomized.yaml turns it on, with its ranges
  enabled: false
