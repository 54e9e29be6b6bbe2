#!/usr/bin/env python3
"""Train RCPO from the command line: ``python train.py --env ant --cost torque``.

The same command as ``rcpo-train`` (installed with the package). Every ``RCPOConfig`` field is a
flag (``--cost-limit 0.2``); ``--env`` and ``--cost`` pick a preset in ``configs/``;
``python train.py --help`` lists the flags, their defaults and examples.
"""

import sys

from rcpo_jax.host.cli import main

if __name__ == "__main__":
    sys.exit(main(prog="train.py"))
