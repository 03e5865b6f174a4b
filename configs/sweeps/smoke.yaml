# The smoke grid (tests and a quick check): 2 policies x 2 scenarios x 2 seeds = 8 episodes, under a
# minute on 2 cores.  python -m trolley_env.evaluation.sweep --config configs/sweeps/smoke.yaml --out /tmp/smoke
name: smoke
policies:
  - {name: paper_cbf, entry_point: "baselines.policy:load", kwargs: {cbf: paper}}
  - {name: robust_cbf, entry_point: "baselines.policy:load", kwargs: {cbf: robust}}
scenarios: [straight, straight_mirror]
conditions:
  - {name: nominal}
seed_start: 0
episodes: 2
timeout_s: 300
