# The reference controller stack (baselines/policy.py): MPC (paper eq. 7) -> DT-CLF -> CBF.
# Loaded strictly (unknown keys are errors naming the field); missing keys keep the defaults of
# baselines.mpc.MpcConfig and trolley_env.safety.SafetyConfig. The control period and the command
# limits come from the environment config: dt is always the env's, and v_max / w_max are capped at
# the env's limits (a lower MPC v_max is a valid tuning choice), so they are not set here.
mpc:
  horizon: 10                     # N (steps), Table I
  lookahead: 0.6                  # arc length from the midpoint's projection to g_m (m), ~ v_max N dt
  q_mpc: [30.0, 30.0, 30.0]       # terminal pose weights on x, y (1/m^2) and psi (1/rad^2)
  r_mpc: [0.1, 0.1, 0.1, 0.1]     # control weights on v0, w0, v1, w1
  v_min: 0.0                      # forward only: the leader leads
  solver: sqpmethod               # Gauss-Newton SQP with daqp, warm-started
  qpsol: daqp
  fallback_solver: ipopt          # retried when the SQP fails; then the previous plan shifted, or a stop
  max_iter: 30
  qp_max_iter: 200
  ipopt_max_iter: 100
  tol: 1.0e-4
  warm_start: true
  search_back: 0.5                # nearest-pose search window around the previous one (m)
  search_ahead: 3.0
safety:
  c: 0.5                          # DT-CLF rate, Table I: V(e_{k+1}) <= (1 - c) V(e_k)
  gamma: 5.0                      # CBF rate (1/s), Table I
  phi_max_deg: 50.0               # steering-angle bound kept by the CBF (deg), Table I
  r_clf: [1.0, 1.0]               # R_CLF on v0, v1
  # R_CBF on v0, w0, v1, w1 (not given in the paper): speed corrections cost 10x, so the CBF steers
  # through the yaw rates and leaves the DT-CLF's speed correction in place. Measured on u_turn (5
  # trolleys, centralized CBF): max |L - L_ref| 2.37 -> 2.00 cm; U-turn planned at 55 deg steering
  # (decentralized): 2.52 -> 1.27 cm; the built-in scenarios with the decentralized CBF are unchanged.
  r_cbf: [10.0, 1.0, 10.0, 1.0]
  eta: [[1.0, 1.0], [1.0, 1.0]]   # decentralized split weights (eqs. 30-32): equal halves
  mode: decentralized             # or centralized (eq. 27); --centralized-cbf
  split_fallback: centralized     # a robot's share infeasible but the constraints not: centralized QP that step
  enable_clf: true                # --no-clf
  enable_cbf: true                # --no-cbf
  # CBF variant (trolley_env/safety/, module docstring): paper, or robust (--robust-cbf): the same rows
  # on the state predicted actuator_tau_s + dead_time_s + dt / 2 ahead with the commands still in the pipeline.
  cbf: paper
  clf: paper                      # DT-CLF variant: paper, or robust (the condition at the same predicted state)
  actuator_tau_s: 0.11            # yaw-rate time constant measured on the PyBullet robots (s)
  dead_time_s: 0.0                # command dead time + pose latency (s): 0 in the nominal sim
  robust_margin_deg: 1.0          # tightening of phi_max for what the prediction misses (deg)
  tolerance: 1.0e-9
