#!/usr/bin/env python3
"""PNG plots of run or sweep folders: ``python plot.py RUN_DIR [RUN_DIR ...]`` (into RUN_DIR/plots).

Same as ``rcpo-plot`` and ``python -m rcpo_jax.host.plots``; see docs/results-tools.md.
"""

import sys

from rcpo_jax.host.plots import main

if __name__ == "__main__":
    sys.exit(main(prog="plot.py"))
