# The planner-free picking policy of the living orchard (issue 16, `make train-proposal-living`):
# issue 15's recipe (training/configs/proposal_ppo8.yaml) trained in the `living` preset: compliant,
# windy cladodes, the live camera (177-element observation, branch ages included), gentle contact.
# The labels and PPO's one-step decisions are its blocked scenes (partial, heavy: an enclosed scene
# has no clear candidate by construction, so nothing to label); the curve adds its enclosed bucket.
# Where no candidate keeps clear the policy pushes straight to the goal (push: the analytic base).
name: proposal_living8
k: 8
seed: 0
world: living
push: true
workers: 2  # the machine's 2 cores: label collection and PPO's two sub-envs
label_seeds: 14000
labels:
  mix: {partial: 0.3, heavy: 0.7}
  uniform: 192  # random candidates per blocked scene
  pool: 24  # the fastest clear ones of them the labels are picked from
  refine: 48  # local steps around the fastest, std 0.03 of the output range
  sigma: 0.03
  labels: 8  # kept per scene: one per output, fastest first, each 0.1 (largest via coordinate) from the others
  spread: 0.1
pretrain_epochs: 60
pretrain_lr: 0.001
pretrain_batch: 256
precision_weight: 0.1
ppo_steps: 100000
time_weight: 1.0
curve_every: 20000
curve_episodes: 30
ppo:
  n_steps: 512  # per sub-env: 1024 one-step decisions per update
  batch_size: 256
  n_epochs: 10
  learning_rate: 0.0001  # fine-tuning the regressed actor
  gamma: 0.99  # one-step episodes: the advantage is reward minus value either way
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  log_std_init: -2.5  # std 0.08 of the output range: search near the regressed proposals
  net_arch: [256, 256]
