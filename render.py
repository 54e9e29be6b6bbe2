#!/usr/bin/env python3
"""Render a rollout of a run's latest checkpoint: ``python render.py RUN_DIR``.

Writes RUN_DIR/render/rollout.html (Brax's viewer) and rollout.mp4 (MuJoCo's renderer, where an
OpenGL context exists). Same as ``rcpo-render`` and ``python -m
rcpo_jax.host.render``; see docs/results-tools.md.
"""

import os
import sys

if __name__ == "__main__":
    import ctypes.util

    # MuJoCo picks its OpenGL backend when first imported: on a headless machine with libEGL
    # (a GPU box, or Mesa), choose EGL before anything imports it.
    if (
        not os.environ.get("MUJOCO_GL")
        and not os.environ.get("DISPLAY")
        and ctypes.util.find_library("EGL") is not None
    ):
        os.environ["MUJOCO_GL"] = "egl"
    from rcpo_jax.host.render import main

    sys.exit(main(prog="render.py"))
