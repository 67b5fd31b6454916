"""rl-zoo3's train.py with sb3_cpl's algorithms: ``python train.py --algo cpl --env drawer-open-v2``."""

from sb3_cpl.zoo import train

if __name__ == "__main__":
    train()
