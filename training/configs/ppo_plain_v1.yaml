# Plain PPO from scratch on DragonFruitPick-v1 (the camera's detections in the observation), no
# planner and no teacher: issue 15's reference for how hard the env is (`make train-plain-v1`).
# ppo_plain.yaml's settings otherwise. Seeds: everything flows from `seed`.
name: ppo_plain_v1
env_version: v1
total_steps: 2000000  # plain PPO explores from scratch: several times the residual's 400k
seed: 0
# 16 sub-envs in one batched step: the policy's forward pass and the vector env's fixed per-step
# costs are shared by 16 env steps, the physics of 16 rollouts splits evenly over 2 threads.
# Measured (eval.benchmarks.vecenv's setup, 2 cores): 16 x 128 gives 1730-1810 PPO steps/s,
# 8 x 256 1465-1500, 8 x 256 with [128, 128] 1420-1600, 8 x 256 with 3 epochs 1530-1590.
n_envs: 16
vec_env: batched
threads: 2  # the machine's 2 cores
residual: false
eval_every: 250000
eval_episodes: 20  # per bucket
checkpoint_every: 250000
ppo:
  # 16 x 128 = 2048 steps per rollout, the residual configs' size: with episodes of up to 150 steps
  # that is 14+ episodes per update; 128 steps per env is ~gamma's horizon (100), and truncated
  # rollouts are bootstrapped from the value function.
  n_steps: 128
  batch_size: 256  # 8 minibatches per epoch
  n_epochs: 5  # 40 gradient steps per rollout: the update costs ~100 us per env step, the env ~450
  learning_rate: 0.0003
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  # std 0.37 of the largest joint-target step: exploration without saturating at the [-1, 1] clip
  log_std_init: -1.0
  net_arch: [256, 256]  # as the residual configs: the same exporter and deployment budget
curriculum:
  enabled: true
  start: 0.1  # mostly free scenes first: without a planner, branches are learned from contacts
  end: 0.5
  step: 0.1
  threshold: 0.8
  window: 100
env: {}
