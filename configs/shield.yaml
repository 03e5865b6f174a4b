# SafetyShield defaults (trolley_env/wrappers.py): SafetyConfig fields; dt, v_max and w_max always follow
# the env. The paper's parameters (c = 0.5, phi_max = 50 deg, eta) except where measured otherwise:
#
# * mode centralized, r_cbf [10, 1, 10, 1]: the decentralized split gives the follower a share of the
#   leader's row, whose only follower term is v1 (through psi_dot); keeping that share changes v1 alone,
#   undoes the DT-CLF's speed balance and pulls the queue apart. Measured with biased random actions on
#   8-trolley random halls (30 episodes, benchmarks/bench_shield.py --only stress): decentralized 29/30
#   distance breaks with the paper's r_cbf [1, 1, 1, 1], 30/30 with [10, 1, 10, 1]; centralized with
#   r_cbf [10, 1, 10, 1]: 0 breaks.
#   Speed corrections cost 10x yaw-rate corrections, so the CBF steers and leaves v to the DT-CLF.
# * gamma 3 (the paper: 5): the wheels lag the command, so the plant overshoots the CBF's approach to
#   the 50 deg bound; on the same stress test gamma 5 peaked at 59.8 deg (0.2 deg from the break),
#   gamma 3 at 54.2 deg.
c: 0.5
gamma: 3.0
phi_max_deg: 50.0
r_clf: [1.0, 1.0]
r_cbf: [10.0, 1.0, 10.0, 1.0]
eta: [[1.0, 1.0], [1.0, 1.0]]
mode: centralized
split_fallback: centralized
enable_clf: true
enable_cbf: true
tolerance: 1.0e-9
# CBF variant (trolley_env/safety/): paper (the filter above on the measured state) or robust (the same
# rows on the state predicted over the actuators' lag and the link's dead time; --robust-cbf).
cbf: paper
clf: paper                        # DT-CLF variant: paper or robust (the condition at the same predicted state)
actuator_tau_s: 0.11              # measured yaw-rate time constant of the PyBullet robots (s)
dead_time_s: 0.0                  # command dead time + pose latency (s): 0 in the nominal sim
robust_margin_deg: 1.0            # tightening of phi_max for what the first-order prediction misses (deg)
