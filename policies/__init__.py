"""The picking policies behind one interface (policies.base.Policy): the scripted pipeline,
RRT-Connect, the learned and residual PPO policies, and their serial deployment (policies.deploy)."""
