"""The host CPU: the LAPACK split rule the deadlock warning mirrors, the warning itself, and
``--cpu-threads`` (which must size XLA's pool, so it is checked in a fresh process)."""

import os
import subprocess
import sys
import types
import warnings

import pytest

from rcpo_jax.host import cli, cpu as host


def numpy_reference_split(batch: int, order: int, threads: int) -> bool:
    """jaxlib's GetLapackBatchChunkSize for a Cholesky, restated: does it split the batch?"""
    if threads <= 1:
        return False
    return batch * (order**3 // 3) >= 200_000


@pytest.mark.parametrize("order", [2, 3, 5, 8, 14, 27])
def test_split_batch_is_the_first_batch_jaxlib_splits(order):
    split = host.lapack_split_batch(order)
    assert numpy_reference_split(split, order, threads=2)
    assert not numpy_reference_split(split - 1, order, threads=2)


def test_one_dof_is_never_split():
    assert host.lapack_split_batch(1) is None
    assert not numpy_reference_split(10**9, 1, threads=2)
    assert host.lapack_deadlock_warning(fake_env(1), 10**9, "cpu", num_threads=2) is None


def test_split_sizes_of_the_mjx_tasks():
    # Ant has 14 dofs, swimmer 5: Ant splits from a couple of hundred envs per call
    assert host.lapack_split_batch(14) == 219
    assert host.lapack_split_batch(5) == 4879


def fake_env(dofs):
    return types.SimpleNamespace(sys=types.SimpleNamespace(nv=dofs))


def test_warning_only_where_the_batch_is_split_on_a_multi_thread_cpu_pool():
    swimmer = fake_env(5)
    warning = host.lapack_deadlock_warning(swimmer, 6144, "cpu", num_threads=2)
    assert warning is not None
    assert "6144 envs" in warning and "4879" in warning and "--cpu-threads 1" in warning
    assert host.lapack_deadlock_warning(swimmer, 4878, "cpu", num_threads=2) is None
    assert host.lapack_deadlock_warning(swimmer, 6144, "cpu", num_threads=1) is None
    assert host.lapack_deadlock_warning(swimmer, 6144, "gpu", num_threads=2) is None
    # an env without a MuJoCo model (the pure-JAX bandit) calls no LAPACK
    assert host.lapack_deadlock_warning(object(), 10**6, "cpu", num_threads=2) is None


def test_the_warning_reads_the_real_mjx_model():
    from rcpo_jax import envs

    ant = envs.make("ant", cost="torque")
    assert host.lapack_deadlock_warning(ant, 219, "cpu", num_threads=2) is not None
    assert host.lapack_deadlock_warning(ant, 218, "cpu", num_threads=2) is None


def test_limit_refuses_a_count_outside_the_available_cpus():
    with pytest.raises(ValueError, match=r"cpu_threads must be in \[1, "):
        host.limit_cpu_threads(0)
    with pytest.raises(ValueError, match="cpu_threads must be in"):
        host.limit_cpu_threads(host.available_cpus() + 1)


def test_limit_refuses_once_a_backend_has_started():
    import jax.numpy as jnp

    jnp.zeros(1).block_until_ready()  # the suite's CPU backend is up
    with pytest.raises(RuntimeError, match="already started"):
        host.limit_cpu_threads(1)


def test_cli_refuses_too_many_threads_before_any_work(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--env", "bandit", "--cost", "square", "--cpu-threads", str(host.available_cpus() + 1)])
    assert "cpu_threads must be in [1, " in capsys.readouterr().err


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity on this OS")
def test_one_thread_gives_xla_a_pool_of_one():
    """The pool is what matters (jaxlib never splits on a pool of one): count XLA's Eigen
    worker threads in a fresh process after --cpu-threads' limit."""
    program = (
        "from rcpo_jax.host.cpu import limit_cpu_threads\n"
        "limit_cpu_threads(1)\n"
        "import os, jax, jax.numpy as jnp\n"
        "x = jnp.eye(3)[None].repeat(4, 0)\n"
        "jax.jit(lambda a: jax.scipy.linalg.cho_factor(a)[0])(x).block_until_ready()\n"
        "names = [open(f'/proc/self/task/{t}/comm').read().strip() for t in os.listdir('/proc/self/task')]\n"
        "print('pool', names.count('tf_XLAEigen'), 'cpus', len(os.sched_getaffinity(0)))\n"
    )
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    out = subprocess.run(
        [sys.executable, "-c", program], capture_output=True, text=True, env=env, check=True, timeout=120
    ).stdout
    assert "pool 1 cpus 1" in out


def test_the_lines_before_compiling_carry_the_warning(monkeypatch, tmp_path):
    """A single run counts its envs per device; a sweep's vmapped members count together."""
    from rcpo_jax.core.config import RCPOConfig
    from rcpo_jax.host.logs import run_header
    from rcpo_jax.host.sweep import Member, sweep_header

    monkeypatch.setattr(host, "available_cpus", lambda: 2)
    cfg = RCPOConfig(
        env="swimmer",
        cost="velocity",
        num_envs=4096,
        batch_size=256,
        num_minibatches=32,
        unroll_length=10,
        num_timesteps=10_000_000,
    )
    ctx = types.SimpleNamespace(
        cfg=cfg, run_dir=tmp_path, trainer=types.SimpleNamespace(config=cfg, env=fake_env(5), mesh=None)
    )
    assert "warning" not in run_header(ctx, 0)  # 4,096 < 4,879
    wide = cfg.replace(num_envs=8192)
    wide_ctx = types.SimpleNamespace(
        cfg=wide, run_dir=tmp_path, trainer=types.SimpleNamespace(config=wide, env=fake_env(5), mesh=None)
    )
    assert "\nwarning: on the CPU, 8192 envs per jitted call" in run_header(wide_ctx, 0)
    members = [
        Member(
            index=seed,
            name=f"rcpo_seed{seed}",
            kind="rcpo",
            seed=seed,
            cost_limit=25.0,
            lambda_init=0.0,
            learn_lambda=True,
        )
        for seed in range(2)
    ]
    header = sweep_header(members)(ctx, 0)
    assert "\nwarning: on the CPU, 8192 envs per jitted call" in header


def test_make_train_warns_library_users(monkeypatch):
    """The library path (Colab's CPU has 2 cores) warns too, naming the library's remedy."""
    from rcpo_jax import RCPOConfig, make_train

    monkeypatch.setattr(host, "available_cpus", lambda: 2)
    at_risk = RCPOConfig(
        env="ant",
        cost="torque",
        cost_limit=0.12,
        num_envs=256,
        batch_size=64,
        num_minibatches=8,
        num_epochs=4,
        unroll_length=10,
        lambda_lr=0.008,
        num_timesteps=51_200,
    )
    with pytest.warns(RuntimeWarning, match=r"limit_cpu_threads\(1\)"):
        make_train(at_risk)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        make_train(at_risk.replace(num_envs=128))  # below Ant's 219
