"""Data-parallel training (``num_devices``, docs/performance.md) on forced CPU host devices.

The suite's process has one CPU device (conftest), and JAX reads ``XLA_FLAGS`` only at import,
so the 4-device cases run in a subprocess (``multidevice_cases.py``, one JSON result) and the
multi-process case in two CLI processes of 2 devices each (``jax.distributed`` on localhost,
gloo collectives). Layout errors, the mesh of one device and the process-0 guard run here.
"""

import json
import os
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

import multidevice_cases as cases
import rcpo_jax
from rcpo_jax import RCPOConfig
from rcpo_jax.core import parallel
from rcpo_jax.host import checkpoints, cli
from rcpo_jax.host.sweep import SweepSpec

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOLERANCE = 1e-5
# The entropy bonus is estimated with per-device noise (entropy_cost = 0 in these cases), so the
# logged estimate alone differs between layouts.
PER_DEVICE_NOISE = ("entropy",)


def _env(devices: int) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}")
    env["PYTHONPATH"] = os.pathsep.join([REPO] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


@pytest.fixture(scope="module")
def four_devices(tmp_path_factory, request):
    """The cases of ``multidevice_cases.py`` on 4 host devices, and its run folder; of the
    equivalence cases only those whose test was selected (each compiles two trainers)."""
    run_dir = tmp_path_factory.mktemp("four_devices")
    selected = {
        item.callspec.params["case"]
        for item in request.session.items
        if getattr(item, "function", None) is test_sharded_run_matches_single_device_with_the_same_global_batch
    }
    equivalences = [case for case in cases.EQUIVALENCES if case in selected]
    done = subprocess.run(
        [sys.executable, os.path.join(REPO, "tests", "multidevice_cases.py"), str(run_dir), ",".join(equivalences)],
        env=_env(4),
        capture_output=True,
        text=True,
        timeout=600,
    )
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    assert done.returncode == 0 and lines, done.stdout[-3000:] + done.stderr[-5000:]
    return json.loads(lines[-1][len("RESULT ") :]), run_dir


@pytest.mark.parametrize("case", [pytest.param("continuous", marks=pytest.mark.slow), "discrete"])
def test_sharded_run_matches_single_device_with_the_same_global_batch(four_devices, case):
    """bandit (tanh-Gaussian, rollout J_C) and risky_chain (categorical, episodes J_C), with the
    normaliser on: 4 devices x 2 envs == 1 device x 8 envs after 3 iterations."""
    result = four_devices[0][case]
    assert result["env_spec"] == "P('devices',)"
    assert result["params"] < TOLERANCE
    assert result["normalizer"] < 1e-4 and result["env_obs"] < TOLERANCE
    assert result["lambda"][0] > 0 and abs(result["lambda"][0] - result["lambda"][1]) < 1e-7
    assert result["episodes"] > 0
    differ = {k: v for k, v in result["metrics"].items() if v > 1e-5 and k not in PER_DEVICE_NOISE}
    assert not differ, differ


def test_parameters_stay_identical_on_every_device(four_devices):
    """Per-device shuffles and entropy noise, two minibatches, clipping: every replicated field
    is bitwise the same on the 4 devices."""
    result = four_devices[0]["replication"]
    assert result["finite"]
    assert all(result["identical"].values()), result["identical"]


def test_layouts_that_do_not_fit_are_clear_errors(four_devices):
    errors = four_devices[0]["errors"]
    assert errors["too_many_devices"].startswith("num_devices: must be at most the 4 device")
    assert errors["num_envs"].startswith("num_envs: must be a multiple of num_devices=4")


def test_sharded_checkpoint_resume_continues_identically(four_devices):
    """CLI on 4 devices: resumed from the checkpoint at 4 to 8 == 8 straight, bitwise, every
    metric row; the state comes back sharded and the policy loads on one device."""
    result = four_devices[0]["resume"]
    assert result["bitwise"] and result["same_rows"]
    assert result["num_devices"] == 4 and result["restored_spec"] == "P('devices',)"
    assert all(result["restored_replicas"].values())
    assert result["policy_action_finite"]


def _without_compilation_cache(env: dict) -> dict:
    # A jax.distributed pair given the suite's persistent compilation cache hangs (process 0
    # never ends); without it the pair runs.
    return {k: v for k, v in env.items() if k != "JAX_COMPILATION_CACHE_DIR"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.slow  # two processes' collectives time out on a loaded 2-core machine; fast stand-in: test_distributed.py
def test_multi_process_run_matches_the_single_process_run(four_devices, tmp_path):
    """Two processes x 2 devices (jax.distributed on localhost) == one process x 4 devices for
    4 iterations: the same checkpoint (saved collectively) and metrics, written once; only
    process 0 prints."""
    _, run_dir = four_devices
    mp_dir = tmp_path / "two_processes"
    port = _free_port()
    flags = cases.CLI_BANDIT + [
        "--checkpoint-every",
        "0",
        "--num-timesteps",
        str(4 * cases.CLI_STEPS_PER_ITERATION),
        "--run-dir",
        str(mp_dir),
        "--distributed",
        "--coordinator-address",
        f"localhost:{port}",
        "--num-processes",
        "2",
    ]
    # Each process writes to its own files, not a pipe: waiting on process 0's pipe while process
    # 1 fills its own (64 KiB of warnings) would block process 1 and, through the collectives,
    # process 0 too.
    logs = [(tmp_path / f"process{i}.out", tmp_path / f"process{i}.err") for i in range(2)]
    procs = []
    for i, (out_file, err_file) in enumerate(logs):
        with open(out_file, "w") as out, open(err_file, "w") as err:
            procs.append(
                subprocess.Popen(
                    [sys.executable, "-m", "rcpo_jax.host.cli", *flags, "--process-id", str(i)],
                    env=_without_compilation_cache(_env(2)),
                    stdout=out,
                    stderr=err,
                    text=True,
                )
            )
    try:
        for proc in procs:
            proc.wait(timeout=300)
    except subprocess.TimeoutExpired:
        pass  # reported below with both processes' output
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()
    outputs = [(out_file.read_text(), err_file.read_text()) for out_file, err_file in logs]
    for i, (proc, (out, err)) in enumerate(zip(procs, outputs)):
        assert proc.returncode == 0, f"process {i} (exit {proc.returncode}): " + out[-2000:] + err[-4000:]
    assert "done:" in outputs[0][0] and "done:" not in outputs[1][0]  # (imports may print)
    assert checkpoints.list_checkpoints(mp_dir) == [4]
    saved, multi = checkpoints.restore(mp_dir, single_device=True)
    assert saved.num_devices == 4  # --distributed: all devices of both processes
    _, single = checkpoints.restore(run_dir / "straight", step=4, single_device=True)
    assert cases.max_difference(single, multi) < TOLERANCE
    lambdas = lambda d: [
        json.loads(line)["lagrange_multiplier"]  # noqa: E731
        for line in (d / "metrics.jsonl").read_text().splitlines()
    ]
    assert lambdas(mp_dir) == pytest.approx(lambdas(run_dir / "straight")[:4], abs=1e-7)


@pytest.mark.slow
def test_scaling_bench_runs_mjx_ant_sharded_on_cpu(tmp_path):
    """python -m bench.scaling --cpu-test on 1 and 4 forced host devices: MJX Ant trains sharded."""
    out = tmp_path / "scaling.json"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench.scaling",
            "--cpu-test",
            "--devices",
            "1,4",
            "--out",
            str(out),
        ],
        env=_env(1),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    rows = json.loads(out.read_text())["rows"]
    assert [r["num_devices"] for r in rows] == [1, 4] and [r["sharded"] for r in rows] == [False, True]
    assert all(r["updates_finite"] and r["env_steps_per_s"] > 0 for r in rows)
    assert rows[1]["num_envs"] == 4 * rows[0]["num_envs"]


# ----- in this process (one device) -----


def test_config_refuses_layouts_that_do_not_split():
    base = dict(
        env="bandit",
        cost="square",
        num_envs=8,
        unroll_length=1,
        batch_size=8,
        num_minibatches=1,
        episode_length=1,
        num_timesteps=64,
        lambda_lr=0.001,
    )
    with pytest.raises(ValueError, match=r"^num_envs: must be a multiple of num_devices=3"):
        RCPOConfig(**base, num_devices=3)
    with pytest.raises(ValueError, match=r"^batch_size: .*multiple of num_devices=4"):
        RCPOConfig(**{**base, "batch_size": 2, "num_minibatches": 4}, num_devices=4)
    with pytest.raises(ValueError, match=r"^num_devices: must be 0"):
        RCPOConfig(**base, num_devices=-1)
    with pytest.raises(ValueError, match=r"^num_devices: must be at most the 1 device"):
        rcpo_jax.make_trainer(RCPOConfig(**base, num_devices=2))
    with pytest.raises(ValueError, match=r"^num_devices: a sweep"):
        SweepSpec(num_seeds=2).validate(RCPOConfig(**base, num_devices=2))
    assert RCPOConfig(**base).num_devices == 1 and rcpo_jax.make_trainer(RCPOConfig(**base)).mesh is None


def test_mesh_of_one_device_runs_the_unsharded_algorithm():
    """The sharded code on a mesh of one device (several minibatches, entropy bonus, normaliser)
    computes what the single-device trainer computes."""
    cfg = RCPOConfig(**{**cases.BANDIT, "num_minibatches": 2, "batch_size": 4, "entropy_cost": 0.01})
    single, single_metrics = jax.jit(rcpo_jax.make_train(cfg))(jax.random.PRNGKey(0))
    trainer = rcpo_jax.make_trainer(cfg, mesh=parallel.make_mesh(1))
    assert trainer.num_devices == 1 and trainer.state_sharding is not None
    assert trainer.collect is None  # the sharded step's collection runs per device, not alone
    meshed, meshed_metrics = jax.jit(trainer.train)(jax.random.PRNGKey(0))
    assert cases.max_difference(single, meshed) < 1e-6
    assert cases.max_difference(single_metrics, meshed_metrics) < 1e-6


def test_only_process_zero_prints_and_writes_logs(tmp_path, monkeypatch, capsys):
    """As process 1 of a multi-process run: no output, no logs or summary; the checkpoint hook
    (collective) still runs."""
    monkeypatch.setattr(parallel, "is_main_process", lambda: False)
    run_dir = tmp_path / "run"
    flags = [f for f in cases.CLI_BANDIT if f != "--quiet"]
    assert cli.main(flags + ["--num-timesteps", "32", "--run-dir", str(run_dir)]) == 0
    assert capsys.readouterr().out == ""
    assert sorted(p.name for p in run_dir.iterdir()) == ["checkpoints"]
    assert checkpoints.list_checkpoints(run_dir) == [2]


def test_distributed_settings_need_the_distributed_flag():
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--env", "bandit", "--cost", "square", "--process-id", "1"])
    assert exit_info.value.code == 2


def test_host_value_reads_replicated_and_local_arrays():
    assert parallel.host_value(jax.numpy.arange(3)).tolist() == [0, 1, 2]
    assert np.asarray(parallel.host_value(np.float32(2.5))) == 2.5


def test_process_barrier_is_a_no_op_in_one_process():
    """The coordination-service barrier before orbax's first collective (its multi-process path
    runs in the two-process test above) does nothing without jax.distributed."""
    assert parallel.wait_for_all_processes("single") is None
