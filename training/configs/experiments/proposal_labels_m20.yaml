# Issue 15 experiment (docs/reports/training.md, "What did not move it"): issue 15's demonstrations
# (the same 14,000 seeds as proposal_ppo8), each label keeping 20 mm from what the camera sees as well
# as the decision's own zones (12 mm), and the regression alone (no PPO), kept at its least held-out loss.
# python -m training.proposal_train --config training/configs/experiments/proposal_labels_m20.yaml --out runs/labels_m20
name: proposal_labels_m20
k: 8
seed: 0
workers: 2
label_seeds: 14000
labels:
  mix: {partial: 0.3, heavy: 0.7}
  uniform: 192
  pool: 24
  refine: 48
  sigma: 0.03
  labels: 8
  spread: 0.1
  margin: 0.02  # the labels' clearance [m]; where none keeps it, the decision's 12 mm
pretrain_epochs: 60
pretrain_lr: 0.001
pretrain_batch: 256
pretrain_best: true
precision_weight: 0.1
ppo_steps: 0
curve_episodes: 30
ppo:
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  learning_rate: 0.0001
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  log_std_init: -2.5
  net_arch: [256, 256]
