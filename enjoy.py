"""rl-zoo3's enjoy.py with sb3_cpl's algorithms: ``python enjoy.py --algo cpl --env drawer-open-v2 -f logs/ --no-render``."""

import sys

from sb3_cpl.zoo import enjoy, run_command

if __name__ == "__main__":
    sys.exit(run_command(enjoy, "enjoy.py"))
