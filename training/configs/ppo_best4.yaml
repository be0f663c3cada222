# PPO residual over the RRT-Connect follower with checked corners (a corner is cut only where the
# line to the next waypoint keeps the planner's margin), a shield on the commanded joint target, a
# penalty on the size of the correction, path-progress shaping, a one-waypoint lookahead, and the
# planner alone in the goal zone; the planner keeps the fastest of 4 attempts (ppo_shielded has one).
# Seeds: everything flows from `seed`.
name: ppo_best4
total_steps: 400000
seed: 0
n_envs: 2
vec_env: batched  # trains the same policy as dummy (the same episode streams: tests/training/test_sb3_vec.py);
# as fast as dummy here: the planning at each reset dominates (eval.benchmarks.vecenv)
residual: true
residual_scale: 0.3
residual_corners: checked
residual_shield: 0.006  # m: half the planner's margin
residual_penalty: 0.05
residual_lookahead: true
residual_goal_zone: 0.03  # rad: the planner alone on the last 3 cm-rad (a steady correction holds the target off the goal)
residual_plans: 4  # the fastest of 4 RRT-Connect attempts per episode (MoveIt's num_planning_attempts)
path_shaping: true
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
  log_std_init: -1.5
  net_arch: [256, 256]
curriculum:
  enabled: true
  start: 0.25
  end: 0.6
  step: 0.1
  threshold: 0.8
  window: 100
env:
  reward:
    collision: -1.0
    hard_collision: -10.0
