"""Test-wide setup: the suite runs on the CPU whatever the machine has."""

import importlib.util
import os
import pathlib

os.environ["JAX_PLATFORMS"] = "cpu"
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1")


def load_bench_module(filename):
    """Import ``bench/FILENAME`` (a script, not a package) as a module for its tests."""
    path = pathlib.Path(__file__).resolve().parents[1] / "bench" / filename
    spec = importlib.util.spec_from_file_location("bench_" + path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
