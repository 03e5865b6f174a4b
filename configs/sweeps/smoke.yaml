# The smoke grid (tests and a quick check): 2 policies x 2 scenarios x 2 seeds = 8 episodes, under a
# minute on 2 cores.  python -m baselines.sweep --config configs/sweeps/smoke.yaml --out /tmp/smoke
name: smoke
policies:
  - {name: paper_cbf, kind: reference, cbf: paper}
  - {name: robust_cbf, kind: reference, cbf: robust}
scenarios: [straight, straight_mirror]
conditions:
  - {name: nominal}
seed_start: 0
episodes: 2
timeout_s: 300
