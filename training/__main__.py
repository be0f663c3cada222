"""`python -m training --config FILE`: PPO training (see training/train.py)."""

import sys

try:
    import stable_baselines3  # noqa: F401
    import torch  # noqa: F401
except ImportError as e:
    print(f"error: training needs the train extra ({e}): pip install -e '.[train]', as make does", file=sys.stderr)
    sys.exit(2)

from training.train import main  # noqa: E402 - after the check, which names what is missing

sys.exit(main())
