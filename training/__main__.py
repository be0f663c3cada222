"""`python -m training --config FILE`: PPO training (see training/train.py)."""

import sys

from training.train import main

sys.exit(main())
