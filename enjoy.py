"""rl-zoo3's enjoy.py with sb3_cpl's algorithms: ``python enjoy.py --algo cpl --env drawer-open-v2 -f logs/ --no-render``."""

from sb3_cpl.zoo import enjoy

if __name__ == "__main__":
    enjoy()
