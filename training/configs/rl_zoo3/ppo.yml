# rl-zoo3 hyperparameters (its hyperparams/<algo>.yml format) for plain PPO on the picking env:
#   python -m rl_zoo3.train --algo ppo --env DragonFruitPick-v0 --gym-packages envs \
#     --conf-file training/configs/rl_zoo3/ppo.yml -f runs/zoo3
# --conf-file is required: without it rl-zoo3 reads its own packaged ppo.yml, has no entry for this
# env and silently trains its `default` entry (SB3's defaults, 1e6 steps).
# Values: training/configs/ppo_plain_v1.yaml (python -m training) mapped onto rl-zoo3's keys: its
# `ppo:` block as SB3 arguments, net_arch and log_std_init in policy_kwargs, VecNormalize as
# training/train.py builds it (observations only, clipped at 10). Not carried over: the curriculum
# (rl-zoo3 trains on the env's default mix throughout), the batched vector env (rl-zoo3 steps a
# DummyVecEnv, or SubprocVecEnv with --vec-env subproc) and the per-bucket evaluation.
DragonFruitPick-v0: &plain-ppo
  n_timesteps: !!float 2e6
  policy: 'MlpPolicy'
  n_envs: 16
  normalize: "dict(norm_obs=True, norm_reward=False, clip_obs=10.0)"
  # success, occlusion bucket and collision per episode in monitor.csv (training.wrappers.MONITOR_KEYS)
  monitor_kwargs: "dict(info_keywords=('is_success', 'occlusion_bucket', 'collision'))"
  n_steps: 128  # 16 x 128 = 2048 steps per rollout
  batch_size: 256
  n_epochs: 5
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[256, 256], log_std_init=-1.0)"

# v1: the camera's detections in the observation (docs/env_v1.md); the same settings.
DragonFruitPick-v1:
  <<: *plain-ppo
