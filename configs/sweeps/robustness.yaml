# The robustness table of the README (issue 8): the reference stack with the paper's CBF, the robust CBF
# and no CBF, the shielded PPO run trained at nominal physics (paper-form CBF in its shield) and the one
# trained under configs/randomized.yaml (robust CBF in its shield), at nominal and randomized physics, on
# random halls. 5 policies x 1 scenario x 2 conditions x 1000 seeds = 10000 episodes (about 2 h on the
# 2-core VM with 2 local workers, docs/robustness.md; on a cluster: --address auto). Rerun:
#   python -m trolley_env.evaluation.sweep --config configs/sweeps/robustness.yaml --out sweeps/robustness [--resume]
name: robustness
policies:
  - {name: reference_paper_cbf, entry_point: "baselines.policy:load", kwargs: {cbf: paper}}
  - {name: reference_robust_cbf, entry_point: "baselines.policy:load", kwargs: {cbf: robust}}
  - {name: reference_no_cbf, entry_point: "baselines.policy:load", kwargs: {cbf: none}}
  - {name: ppo_shielded, entry_point: "agents.policy:load", kwargs: {run: agents/pretrained/ppo_shielded, shield: true}}
  - name: ppo_shielded_randomized
    entry_point: "agents.policy:load"
    kwargs: {run: agents/pretrained/ppo_shielded_randomized, shield: true, cbf: robust}
scenarios: [random]
conditions:
  - {name: nominal}
  - {name: randomized, env_config: configs/randomized.yaml}
seed_start: 5000        # the issue's random-hall seeds (--scenario random --seed 5000)
episodes: 1000
timeout_s: 600
