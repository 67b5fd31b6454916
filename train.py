"""rl-zoo3's train.py with sb3_cpl's algorithms: ``python train.py --algo cpl --env drawer-open-v2``."""

import sys

from sb3_cpl.zoo import run_command, train

if __name__ == "__main__":
    sys.exit(run_command(train, "train.py"))
