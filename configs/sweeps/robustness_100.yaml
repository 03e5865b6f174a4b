# The robustness table of the README (issue 8): the reference stack with the paper's CBF, the robust CBF
# and no CBF, and the shielded PPO run, at nominal and randomized physics, on random halls.
# The same grid with 100 seeds per cell (800 episodes): what this repository has measured so far.
#   python -m baselines.sweep --config configs/sweeps/robustness_100.yaml --out sweeps/robustness_100 [--resume]
name: robustness_100
policies:
  - {name: reference_paper_cbf, kind: reference, cbf: paper}
  - {name: reference_robust_cbf, kind: reference, cbf: robust}
  - {name: reference_no_cbf, kind: reference, cbf: none}
  - {name: ppo_shielded, kind: ppo, run: agents/pretrained/ppo_shielded, shield: true}
scenarios: [random]
conditions:
  - {name: nominal}
  - {name: randomized, env_config: configs/randomized.yaml}
seed_start: 5000        # the issue's random-hall seeds (--scenario random --seed 5000)
episodes: 100
timeout_s: 600
