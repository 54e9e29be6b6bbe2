#!/usr/bin/env python3
"""Train RCPO from the command line: ``python train.py --env ant --cost torque``.

Every ``RCPOConfig`` field is a flag (``--cost-limit 0.2``); ``--preset`` picks a file in
``configs/``; ``python train.py --help`` lists them all.
"""

import sys

from rcpo_jax.host.cli import main

if __name__ == "__main__":
    sys.exit(main())
