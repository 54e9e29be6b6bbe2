"""Imports ``mujoco.mjx`` without the lines its optional Warp backend prints when warp-lang is
not installed ("Failed to import warp: ...", "Failed to import mujoco_warp: ..."): without the
``[warp]`` extra that is the expected state, and the lines read like an error to a new user.
Any other output of the import passes through. ``envs`` imports this module first, before Brax
(which imports MJX) loads."""

from __future__ import annotations

import contextlib
import io
import sys

WARP_PROBE_LINES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def import_mjx_quietly() -> None:
    """Imports ``mujoco.mjx`` (once per process), dropping only ``WARP_PROBE_LINES``."""
    if "mujoco.mjx" in sys.modules:
        return
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        import mujoco.mjx  # noqa: F401  heavy: MuJoCo and JAX; mujoco-mjx probes for Warp here
    for line in printed.getvalue().splitlines(keepends=True):
        if not line.startswith(WARP_PROBE_LINES):
            sys.stdout.write(line)


import_mjx_quietly()
