# PPO trained inside the SafetyShield on random airport halls (3-8 trolleys): python -m agents.train_ppo
# --config configs/ppo_shielded.yaml. Fields and units: agents/config.py (TrainConfig); unknown keys are errors.
env_id: TrolleyQueue-v0
scenarios: [random]            # built-in names, YAML files, random (3-8 trolleys) or random:N; one per reset
curriculum: []                 # e.g. [{scenarios: [straight, right_angle], until_steps: 200000}, {scenarios: [random]}]
env_config: null               # env YAML; null: the defaults (configs/env.yaml), the reward included
shield:
  enabled: true
  penalty: 0.5                 # reward -= 0.5 * correction^2 (normalised units): lean on the shield less
  observe_correction: true     # the policy sees the shield's last correction (4 entries)
  config: {}                   # SafetyConfig overrides of configs/shield.yaml
action:                        # the policy corrects a pure-pursuit tracker's command (trolley_env/residual.py)
  mode: residual               # direct (the action is the command) learned on 1 of 3 independent seeds
  residual_scale: 0.3          # +-1 moves the tracker's command by 0.3 of the limits (0.5 learned to stall)
  tracker_speed: null          # m/s; null: the env's v_max
  tracker_lookahead: 0.6       # m
normalize:
  observation: true
  reward: false
  clip_obs: 10.0
eval:
  every_steps: 25000
  episodes: 30
  seed: 10000000               # held-out eval halls: seeds 10,000,000.. (training: seed * 1000 + i)
  workers: 1                   # eval envs in own processes if > 1: same episodes bit for bit (slower here: bench_eval.py)
timesteps: 100000             # five seeds of three configs in one session on two cores; the residual starts at the tracker (100 of 100 halls alone)
n_envs: 4                      # parallel training envs
vec_env: dummy                 # dummy: in the training process (1.15x as fast on 2 cores); subproc: a process each
torch_threads: 1               # torch's CPU threads for the policy's passes and updates (2: the same steps/s here)
seed: 0
checkpoint_every: 50000
ppo:                           # flat stable-baselines3 PPO keyword arguments
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs:
    net_arch: [64, 64]
    activation_fn: tanh
    log_std_init: -1.0           # initial action std 0.37 (SB3 default 1.0: +-1 noise on every command)
