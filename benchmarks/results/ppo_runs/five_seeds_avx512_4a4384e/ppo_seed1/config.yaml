env_id: TrolleyQueue-v0
scenarios:
- random
curriculum: []
env_config: null
shield:
  enabled: false
  penalty: 0.0
  observe_correction: false
  config: {}
action:
  mode: residual
  residual_scale: 0.3
  tracker_speed: null
  tracker_lookahead: 0.6
normalize:
  observation: true
  reward: false
  clip_obs: 10.0
eval:
  every_steps: 25000
  episodes: 30
  seed: 10000000
  workers: 1
timesteps: 100000
n_envs: 4
vec_env: dummy
seed: 1
checkpoint_every: 50000
torch_threads: 1
ppo:
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  learning_rate: 0.0003
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs:
    net_arch:
    - 64
    - 64
    activation_fn: tanh
    log_std_init: -1.0
