# An imperfect world for TrolleyQueue-v0 (EnvConfig.randomization; trolley_env/backends/imperfect.py).
# Every other section keeps the defaults of configs/env.yaml. Each factor is a range [low, high] drawn
# uniformly at every reset from the env's seeded np_random (reset(seed=...) repeats it); the draws are the
# reset's info["physics"]. Ranges are what we expect between halls, fleets and days, not worst cases:
randomization:
  enabled: true
  # --- per reset: the physics ---
  # 15 kg empty trolley [R, 4.2]; other models and forgotten items make some heavier (+ ~5 kg), a
  # lighter aluminium model exists (-2 kg).
  trolley_mass: [13.0, 20.0]
  # omni wheels on smooth terrazzo ~0.01; worn castors, tile joints and rubber mats up to ~0.04.
  rolling_resistance: [0.01, 0.04]
  # nested trolleys: ~1 cm play per joint (DESIGN.md 2), worn nests up to 2 cm, new ones 0.5 cm.
  free_play: [0.005, 0.02]
  # the nesting spring is not measured: +-50% around the nominal 40 kN/m.
  stiffness: [20000.0, 60000.0]
  # fastener holding force: +-20% around 180 N (wear, how deep the trolleys nest).
  holding_force: [145.0, 215.0]
  # traction limit 250 N nominal: battery state of charge and motor temperature, -20% / +10%.
  drive_force_max: [200.0, 275.0]
  # tyre grip 0.8 nominal: dusty or damp floor down to 0.6, clean dry floor up to 0.9.
  lateral_grip: [0.6, 0.9]
  # 40 kg robot; battery packs and a sensor mast add up to 10 kg.
  robot_mass: [38.0, 50.0]
  # --- per step: sensing and actuation (levels drawn per reset, samples per step) ---
  # motion capture (vrpn_mocap): sub-millimetre when all markers are seen, a few mm with occlusions.
  pose_noise: [0.0005, 0.003]
  yaw_noise_deg: [0.1, 0.5]
  # mocap processing + Zenoh over Wi-Fi: 10-50 ms from the camera exposure to the controller.
  latency_s: [0.01, 0.05]
  # command path to the wheels (Zenoh, ROS 2 driver, motor controller): 20-60 ms.
  dead_time_s: [0.02, 0.06]
  # a Python control loop at 10 Hz on a loaded laptop: up to +-10 ms per instant.
  jitter_s: [0.0, 0.01]
  # the robots' velocities come from mocap pose differences, as on the real robots.
  velocity_from_poses: true
