# rl-zoo3 hyperparameters (its hyperparams/<algo>.yml format) for TD3 on the picking env (actions
# Box [-1, 1]^6):
#   python -m rl_zoo3.train --algo td3 --env DragonFruitPick-v0 --gym-packages envs \
#     --conf-file training/configs/rl_zoo3/td3.yml -f runs/zoo3
# --conf-file is required (rl-zoo3's own td3.yml has no entry for this env: it would train `default`).
# rl-zoo3's MuJoCo TD3 settings (Gaussian exploration noise of std 0.1, 10k random steps first) with
# the [256, 256] networks of the PPO configs and observation normalization.
DragonFruitPick-v0: &plain-td3
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  normalize: "dict(norm_obs=True, norm_reward=False, clip_obs=10.0)"
  monitor_kwargs: "dict(info_keywords=('is_success', 'occlusion_bucket', 'collision'))"
  learning_starts: 10000
  buffer_size: 1000000
  batch_size: 256
  learning_rate: !!float 1e-3
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[256, 256])"

DragonFruitPick-v1:
  <<: *plain-td3
