#!/usr/bin/env python3
"""Evaluate a run's latest checkpoint: ``python evaluate.py RUN_DIR --episodes 100``.

Prints reward, J_C vs alpha and the violation rate, and writes RUN_DIR/eval.json. Same as
``rcpo-eval`` and ``python -m rcpo_jax.host.evaluate``; see docs/results-tools.md.
"""

import sys

from rcpo_jax.host.evaluate import main

if __name__ == "__main__":
    sys.exit(main(prog="evaluate.py"))
