"""bench/throughput.py's and bench/variants.py's pure helpers (the GPU measurements run only in bench/)."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

from bench import brax_ppo, fusions, throughput, variants
from rcpo_jax.core.presets import load_preset

REPO = pathlib.Path(__file__).resolve().parents[1]


def test_time_breakdown_splits_a_step_into_rollout_and_sgd():
    # 4 epochs take 1.0 s, 1 epoch 0.4 s: an epoch is 0.2 s, so SGD 0.8 s and rollout + GAE 0.2 s;
    # 327,680 steps at a raw 1.6384M steps/s is 0.2 s of physics.
    results = [
        dict(name="rcpo-4096", status="ok", median_step_s=1.0, env_steps_per_call=327_680),
        dict(name="rcpo-4096-epochs1", status="ok", median_step_s=0.4, env_steps_per_call=327_680),
        dict(name="limit-4096", status="ok", steps_per_s=1_638_400.0),
    ]
    split = variants.time_breakdown(results, 4096, num_epochs=4)
    assert split == pytest.approx(dict(step_s=1.0, sgd_s=0.8, rollout_and_gae_s=0.2, env_physics_s=0.2))


def test_time_breakdown_splits_the_rollout_with_the_rollout_alone_variants():
    # rollout + GAE 0.2 s of which the policy rollout alone is 0.15 s (GAE and the rest 0.05 s);
    # random actions through our wrappers 0.12 s against 0.1 s of raw physics (Brax's wrappers):
    # our wrappers 0.02 s, policy and bookkeeping 0.03 s.
    results = [
        dict(name="rcpo-4096", status="ok", median_step_s=1.0, env_steps_per_call=327_680),
        dict(name="rcpo-4096-epochs1", status="ok", median_step_s=0.4, env_steps_per_call=327_680),
        dict(name="limit-4096", status="ok", steps_per_s=3_276_800.0),
        dict(name="rollout-4096-policy", status="ok", median_call_s=0.15),
        dict(name="rollout-4096-random", status="ok", median_call_s=0.12),
        dict(name="rcpo-4096-perarray", status="ok", median_step_s=1.1, env_steps_per_call=327_680),
        dict(name="rcpo-4096-bf16", status="ok", median_step_s=0.95, env_steps_per_call=327_680),
    ]
    split = variants.time_breakdown(results, 4096, num_epochs=4)
    assert split == pytest.approx(
        dict(
            step_s=1.0,
            sgd_s=0.8,
            rollout_and_gae_s=0.2,
            env_physics_s=0.1,
            rollout_s=0.15,
            gae_and_rest_s=0.05,
            our_wrappers_s=0.02,
            policy_and_bookkeeping_s=0.03,
            flat_optimizer_saving_s=0.1,
            bf16_critic_saving_s=0.05,
        )
    )


def test_time_breakdown_needs_both_rcpo_variants():
    results = [
        dict(name="rcpo-4096", status="ok", median_step_s=1.0, env_steps_per_call=1),
        dict(name="rcpo-4096-epochs1", status="skipped"),
    ]
    assert variants.time_breakdown(results, 4096) is None


def test_breakdown_variant_passes_the_config_checks():
    # The one-epoch variant has 32 actor updates per iteration, so its lambda_lr must be below
    # 3e-4 x 32 for RCPOConfig's timescale check (the first GPU run failed there).
    from rcpo_jax import RCPOConfig

    args = throughput.build_parser().parse_args(
        ["--sizes", "4096", "--parts", "rcpo", "--breakdown", "--triton-variant"]
    )
    for spec in variants.plan(args):
        cfg = RCPOConfig(
            env="ant",
            cost="torque",
            num_envs=spec["num_envs"],
            batch_size=2048,
            num_minibatches=32,
            **spec["overrides"],
        )
        assert cfg.num_epochs in (1, 4)


@pytest.mark.parametrize("task", brax_ppo.bench_tasks())
def test_each_env_runs_at_its_own_presets_ppo_settings(task):
    # --env TASK: every worker carries the task, and Brax's PPO and rcpo-jax both take
    # configs/TASK_torque.json's PPO settings; the configs pass RCPOConfig's checks at every size.
    preset = load_preset(f"{task}_torque")
    args = throughput.build_parser().parse_args(["--env", task, "--breakdown", "--option-variants"])
    specs = throughput.worker_plan(args)
    assert [dict(spec, task=task) for spec in variants.plan(args)] == specs
    assert {spec["task"] for spec in specs} == {task}
    settings = brax_ppo.brax_settings(task)
    assert {field: settings[brax] for brax, field in brax_ppo.BRAX_PPO_FIELDS} == {
        field: preset[field] for _, field in brax_ppo.BRAX_PPO_FIELDS
    }
    for spec in specs:
        if spec["kind"] not in ("rcpo", "rollout"):
            continue
        cfg, kwargs, _ = throughput.rcpo_config(spec["num_envs"], spec["overrides"], spec["task"])
        assert (cfg.env, cfg.cost, cfg.num_envs) == (task, preset["cost"], spec["num_envs"])
        for _, field in brax_ppo.BRAX_PPO_FIELDS:
            if field not in ("num_envs", *spec["overrides"]):
                assert getattr(cfg, field) == preset[field], (spec["name"], field)


def test_halfcheetah_workers_take_the_halfcheetah_preset():
    args = throughput.build_parser().parse_args(["--env", "halfcheetah", "--parts", "ppo,rcpo", "--sizes", "1024"])
    ppo, rcpo = throughput.worker_plan(args)
    assert ppo["task"] == rcpo["task"] == "halfcheetah"
    cfg, _, dropped = throughput.rcpo_config(rcpo["num_envs"], rcpo["overrides"], rcpo["task"])
    preset = load_preset("halfcheetah_torque")
    assert (cfg.unroll_length, cfg.batch_size, cfg.num_epochs, cfg.discount) == (
        preset["unroll_length"],
        preset["batch_size"],
        preset["num_epochs"],
        preset["discount"],
    )
    assert dropped == ["discounting", "learning_rate"]
    assert brax_ppo.brax_settings("halfcheetah")["num_updates_per_batch"] == preset["num_epochs"]


def test_an_unknown_env_is_refused_naming_the_allowed_ones_before_any_worker(monkeypatch, capsys):
    def no_run(args):
        raise AssertionError("orchestrate reached with an unknown --env")

    monkeypatch.setattr(throughput, "orchestrate", no_run)
    with pytest.raises(SystemExit):
        throughput.main(["--env", "pong", "--cpu-test"])
    err = capsys.readouterr().err
    assert "--env" in err and "pong" in err
    assert all(task in err for task in brax_ppo.bench_tasks())
    assert {"ant", "halfcheetah", "humanoid"} <= set(brax_ppo.bench_tasks())
    assert "playground" not in brax_ppo.bench_tasks()  # its preset's env is a playground: task
    with pytest.raises(ValueError, match=r"--env: must be one of \[.*'halfcheetah'.*got 'pong'"):
        brax_ppo.task_config_values("pong", 8)


def test_plan_runs_the_training_size_triple_first():
    # A budget cut drops the tail of the plan, so limit, Brax PPO and rcpo-jax at 4096 envs (the
    # two target ratios) and the time breakdown come first, then the other sizes, then Triton.
    args = throughput.build_parser().parse_args(
        ["--breakdown", "--triton-variant", "--cmdbuf-variant", "--ppo-steps", "2", "--ppo-short-steps", "1"]
    )
    names = [spec["name"] for spec in variants.plan(args)]
    assert names[:7] == [
        "limit-4096",
        "ppo-4096",
        "rcpo-4096",
        "rcpo-4096-epochs1",
        "rollout-4096-policy",
        "rollout-4096-random",
        "rcpo-4096-perarray",
    ]
    assert names[7] == "rcpo-4096-bf16"
    assert names[8:14] == ["limit-16384", "ppo-16384", "rcpo-16384", "limit-1024", "ppo-1024", "rcpo-1024"]
    assert names[14:] == [
        "rcpo-4096-triton",
        "rcpo-4096-cmdbuf",
        "limit-4096-triton",
        "limit-4096-cmdbuf",
        "ppo-4096-triton",
        "ppo-4096-cmdbuf",
    ]
    flags = {spec["name"]: spec["env"]["XLA_FLAGS"] for spec in variants.plan(args) if "env" in spec}
    assert flags["rcpo-4096-cmdbuf"].endswith("--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL")
    assert flags["limit-4096-triton"].endswith("--xla_gpu_triton_gemm_any=true")
    ppo = {spec["name"]: spec for spec in variants.plan(args) if spec["kind"] == "ppo"}
    assert ppo["ppo-4096"]["num_timesteps"] == 2 and ppo["ppo-4096"]["measure_policies"]
    assert ppo["ppo-1024"]["num_timesteps"] == 1 and not ppo["ppo-1024"]["measure_policies"]


def test_plan_with_one_size_puts_the_breakdown_after_it():
    args = throughput.build_parser().parse_args(["--sizes", "4096", "--parts", "limit,rcpo", "--breakdown"])
    assert [spec["name"] for spec in variants.plan(args)] == [
        "limit-4096",
        "rcpo-4096",
        "rcpo-4096-epochs1",
        "rollout-4096-policy",
        "rollout-4096-random",
        "rcpo-4096-perarray",
        "rcpo-4096-bf16",
    ]


def test_option_variants_alone_follow_the_training_size():
    args = throughput.build_parser().parse_args(["--sizes", "4096,1024", "--parts", "rcpo", "--option-variants"])
    assert [spec["name"] for spec in variants.plan(args)] == [
        "rcpo-4096",
        "rcpo-4096-perarray",
        "rcpo-4096-bf16",
        "rcpo-1024",
    ]
    overrides = {spec["name"]: spec["overrides"] for spec in variants.plan(args)}
    assert overrides["rcpo-4096-perarray"] == dict(flat_optimizer_state=False)


def test_plan_without_the_training_size_still_runs_the_breakdown():
    args = throughput.build_parser().parse_args(["--sizes", "1024", "--parts", "rcpo", "--breakdown"])
    assert [spec["name"] for spec in variants.plan(args)] == [
        "rcpo-1024",
        "rcpo-4096-epochs1",
        "rollout-4096-policy",
        "rollout-4096-random",
        "rcpo-4096-perarray",
        "rcpo-4096-bf16",
    ]


def test_fusion_counter_counts_fusion_calls_per_computation():
    hlo = "\n".join(
        [
            "%fused_computation.1 (p: f32[4]) -> f32[4] {",
            "  ROOT %a = f32[4] add(p, p)",
            "}",
            "%body.7 (c: f32[4]) -> f32[4] {",
            "  %f1 = f32[4] fusion(c), kind=kLoop, calls=%fused_computation.1",
            "  ROOT %f2 = f32[4] fusion(%f1), kind=kLoop, calls=%fused_computation.1",
            "}",
            "ENTRY %main.3 (x: f32[4]) -> f32[4] {",
            "  ROOT %f = f32[4] fusion(x), kind=kLoop, calls=%fused_computation.1",
            "}",
        ]
    )
    counts = fusions.fusions_per_computation(hlo)
    assert counts == {"fused_computation.1": 0, "body.7": 2, "main.3": 1}
    assert fusions.largest(counts, 2) == [2, 1]


@pytest.mark.slow
def test_rcpo_worker_runs_init_compiled_outside_its_timed_turn(tmp_path):
    """The rcpo-jax worker end to end on MJX Ant (8 envs, CPU): init is compiled before the
    worker's turn, so inside the turn it only runs (an eager 4096-env MJX init took ~66 s of each
    turn on an H100), and the timed train_steps compile nothing."""
    env = dict(os.environ, OUT=str(tmp_path), JAX_PLATFORMS="cpu")
    done = subprocess.run(
        [sys.executable, "-m", "bench.throughput", "--cpu-test", "--parts", "rcpo", "--sizes", "8"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    (result,) = json.loads((tmp_path / "throughput.json").read_text())["results"]
    assert result["status"] == "ok", result
    assert result["init_compile_s"] > 10 * result["init_s"]
    assert result["compiles_during_timed_calls"]["backend_compiles"] == 0
    assert result["steps_per_s"] > 0


@pytest.mark.slow
def test_rollout_alone_variants_time_one_train_steps_collection():
    """The breakdown's rollout-alone workers on MJX Ant (8 envs, CPU): each times one iteration's
    env steps (U unrolls x T steps x B envs), compiled ahead, so nothing compiles in its turn."""
    overrides = dict(batch_size=8, num_minibatches=2, lambda_lr=1e-4)
    for mode in ("policy", "random"):
        result = throughput.bench_rollout(8, mode, iters=2, overrides=overrides)
        cfg, *_ = throughput.rcpo_trainer(8, overrides)
        assert result["env_steps_per_call"] == cfg.env_steps_per_iteration
        assert result["compiles_during_device_phase"]["backend_compiles"] == 0
        assert result["median_call_s"] > 0 and result["steps_per_s"] > 0
    with pytest.raises(ValueError, match="mode"):
        throughput.bench_rollout(8, "greedy", overrides=overrides)
