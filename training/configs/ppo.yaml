# The first PPO residual (ppo_residual, no longer in the zoo: docs/reports/training.md, run 2): over
# the RRT-Connect follower with loose corners, no shield. `make train` runs ppo_best4.yaml.
# Seeds: everything flows from `seed`.
name: ppo_residual
total_steps: 400000
seed: 0
n_envs: 2
vec_env: dummy  # as its run; batched trains the same policy (tests/training/test_sb3_vec.py)
residual: true
residual_scale: 0.3
eval_every: 50000
eval_episodes: 20
checkpoint_every: 25000
ppo:
  n_steps: 1024
  batch_size: 256
  n_epochs: 5
  learning_rate: 0.0003
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  log_std_init: -1.0
  net_arch: [256, 256]
curriculum:
  enabled: true
  start: 0.25
  end: 0.6
  step: 0.1
  threshold: 0.8
  window: 100
env: {}
