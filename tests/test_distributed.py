"""The distributed code path (``--distributed``: ``jax.distributed`` on localhost, the
coordination-service barrier, orbax's collective checkpoint manager) in ONE process of 2 host
devices, against the same run without ``--distributed``: the fast stand-in for the two-process
test in tests/test_multidevice.py, which is in the slow suite because two processes set up their
collectives too slowly on a loaded 2-core machine."""

import json
import os
import socket
import subprocess
import sys

import pytest

import multidevice_cases as cases
from rcpo_jax.host import checkpoints

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ITERATIONS = 4


def _env() -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS="--xla_force_host_platform_device_count=2")
    env["PYTHONPATH"] = os.pathsep.join([REPO] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _train(run_dir, extra):
    flags = cases.CLI_BANDIT + [
        "--checkpoint-every",
        "2",
        "--num-timesteps",
        str(ITERATIONS * cases.CLI_STEPS_PER_ITERATION),
        "--run-dir",
        str(run_dir),
    ]
    done = subprocess.run(
        [sys.executable, "-m", "rcpo_jax.host.cli", *flags, *extra],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-4000:]
    return done


@pytest.mark.slow
def test_one_distributed_process_matches_the_same_run_without_distributed(tmp_path):
    distributed = _train(
        tmp_path / "distributed",
        [
            "--distributed",
            "--coordinator-address",
            f"localhost:{_free_port()}",
            "--num-processes",
            "1",
            "--process-id",
            "0",
        ],
    )
    _train(tmp_path / "plain", ["--num-devices", "2"])
    assert "done:" in distributed.stdout
    assert checkpoints.list_checkpoints(tmp_path / "distributed") == [2, 4]
    saved, restored = checkpoints.restore(tmp_path / "distributed", single_device=True)
    assert saved.num_devices == 2  # --distributed: every device of the process
    _, plain = checkpoints.restore(tmp_path / "plain", single_device=True)
    assert cases.max_difference(plain, restored) == 0.0
    rows = lambda d: [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]  # noqa: E731
    assert [r["lagrange_multiplier"] for r in rows(tmp_path / "distributed")] == [
        r["lagrange_multiplier"] for r in rows(tmp_path / "plain")
    ]
