"""PPO training (stable-baselines3) of the residual or direct policy: `python -m training`; needs the train extra."""
