# rl-zoo3 hyperparameters (its hyperparams/<algo>.yml format) for A2C on the picking env:
#   python -m rl_zoo3.train --algo a2c --env DragonFruitPick-v0 --gym-packages envs \
#     --conf-file training/configs/rl_zoo3/a2c.yml -f runs/zoo3
# --conf-file is required (rl-zoo3's own a2c.yml has no entry for this env: it would train `default`).
# rl-zoo3's continuous-control A2C settings (its pybullet entries) with ppo.yml's env side: 16 envs,
# observation normalization, the [256, 256] networks and log_std_init of the plain PPO config.
DragonFruitPick-v0: &plain-a2c
  n_timesteps: !!float 2e6
  policy: 'MlpPolicy'
  n_envs: 16
  normalize: "dict(norm_obs=True, norm_reward=False, clip_obs=10.0)"
  monitor_kwargs: "dict(info_keywords=('is_success', 'occlusion_bucket', 'collision'))"
  n_steps: 8  # 16 x 8 = 128 steps per update
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.9
  ent_coef: 0.0
  vf_coef: 0.4
  max_grad_norm: 0.5
  use_rms_prop: true
  normalize_advantage: false
  policy_kwargs: "dict(net_arch=[256, 256], log_std_init=-1.0)"

DragonFruitPick-v1:
  <<: *plain-a2c
