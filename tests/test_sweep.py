"""Sweeps: seeds x (cost limits + fixed-lambda baselines) vmapped in one jit through the CLI;
each member must be the single run with the same seed and settings, its evaluations those of
its own state."""

import contextlib
import csv
import io
import json
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

import rcpo_jax
from rcpo_jax.host import cli, evals, sweep
from rcpo_jax.host.results import load_metrics, read_jsonl
from rcpo_jax.core.config import RCPOConfig
import tiny_bandit

FLAGS = [
    *tiny_bandit.BANDIT,
    "--num-timesteps",
    "640",
    "--actor-lr",
    "0.003",
    "--critic-lr",
    "0.01",
    "--no-normalize-observations",
    "--seed",
    "3",
    "--num-evals",
    "2",
]
EVALUATED = (20, 40)  # the iterations of the evaluations, 40 iterations in all
SWEEP_FLAGS = ["--seeds", "2", "--cost-limits", "0.1,0.4", "--fixed-lambda", "0,1"]


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """(sweep folder, base config, printed output) of a 2 seeds x (2 alphas + 2 baselines) sweep."""
    run_dir = tmp_path_factory.mktemp("sweep") / "run"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert (
            cli.main(FLAGS + SWEEP_FLAGS + ["--run-dir", str(run_dir), "--log-every", "20", "--progress", "lines"]) == 0
        )
    cfg = RCPOConfig.from_dict(json.loads((run_dir / "config.json").read_text()))
    return run_dir, cfg, out.getvalue()


def member_list(run_dir):
    return json.loads((run_dir / "sweep.json").read_text())["members"]


def test_members_are_seeds_times_limits_and_baselines(swept):
    run_dir, cfg, _ = swept
    members = member_list(run_dir)
    assert [m["name"] for m in members] == [
        "rcpo_alpha0.1_seed3",
        "rcpo_alpha0.4_seed3",
        "fixed_lambda0_seed3",
        "fixed_lambda1_seed3",
        "rcpo_alpha0.1_seed4",
        "rcpo_alpha0.4_seed4",
        "fixed_lambda0_seed4",
        "fixed_lambda1_seed4",
    ]
    baselines = [m for m in members if m["kind"] == "fixed_lambda"]
    assert all(not m["learn_lambda"] and m["cost_limit"] == cfg.resolved_cost_limit for m in baselines)


def test_each_member_matches_the_single_run_with_its_seed_and_settings(swept):
    run_dir, cfg, _ = swept
    from rcpo_jax import make_trainer

    train = jax.jit(make_trainer(cfg).train)
    for member in member_list(run_dir):
        _, single = train(
            jax.random.PRNGKey(member["seed"]), member["cost_limit"], member["lambda_init"], member["learn_lambda"]
        )
        swept_metrics = load_metrics(run_dir / "members" / member["name"])
        for name in ("lagrange_multiplier", "constraint_estimate"):
            np.testing.assert_allclose(
                swept_metrics[name], np.asarray(single[name]), rtol=2e-3, atol=1e-5, err_msg=f"{member['name']}: {name}"
            )
        if not member["learn_lambda"]:
            assert np.all(swept_metrics["lagrange_multiplier"] == np.float32(member["lambda_init"]))


def test_an_rcpo_member_matches_the_cli_single_run_of_its_config(swept, tmp_path):
    run_dir, _, _ = swept
    name = "rcpo_alpha0.4_seed4"
    member_cfg = RCPOConfig.from_dict(json.loads((run_dir / "members" / name / "config.json").read_text()))
    assert member_cfg.seed == 4 and member_cfg.cost_limit == 0.4
    from rcpo_jax.host.logs import JsonlLogger
    from rcpo_jax.host.runner import run_training

    (tmp_path / "single").mkdir()
    run_training(member_cfg, tmp_path / "single", [JsonlLogger()], log_every=20)
    single = load_metrics(tmp_path / "single")
    member = load_metrics(run_dir / "members" / name)
    for metric in ("lagrange_multiplier", "constraint_estimate", *evals.EVAL_METRICS):
        np.testing.assert_allclose(member[metric], single[metric], rtol=2e-3, atol=1e-5, err_msg=metric)


def test_each_members_evaluations_are_those_of_its_own_state(swept):
    """Every member is evaluated after 20 and 40 iterations, with its own seed's keys and alpha:
    the last evaluation equals evaluate_policy of the member's final checkpoint."""
    from rcpo_jax.host import checkpoints

    run_dir, _, _ = swept
    for member in member_list(run_dir):
        folder = run_dir / "members" / member["name"]
        rows = read_jsonl(folder / "metrics.jsonl")
        assert [r["iteration"] for r in rows if evals.is_evaluated(r)] == list(EVALUATED)
        cfg, policy = checkpoints.load_policy(folder)
        assert (cfg.seed, cfg.cost_limit) == (member["seed"], member["cost_limit"])
        key = evals.eval_key(member["seed"], EVALUATED[-1])
        apart = rcpo_jax.evaluate_policy(cfg, policy, cfg.num_eval_envs, key, cost_limit=member["cost_limit"])
        last = rows[-1]
        assert last[evals.EVAL_RETURN] == pytest.approx(apart["reward_mean"], rel=1e-5), member["name"]
        assert last[evals.EVAL_J_C] == pytest.approx(apart["constraint_mean"], rel=1e-5), member["name"]
        assert last["eval/violation_rate"] == apart["violation_rate"]
        final = json.loads((folder / "summary.json").read_text())["final_eval"]
        assert final["J_C"] == last[evals.EVAL_J_C] and final["cost_limit"] == member["cost_limit"]
        assert final["feasible"] == (last[evals.EVAL_J_C] <= member["cost_limit"])
        assert final["num_episodes"] == cfg.num_eval_envs == 128


def test_results_table_is_printed_and_saved(swept):
    run_dir, cfg, out = swept
    results = json.loads((run_dir / "results.json").read_text())
    assert len(results) == 8
    with open(run_dir / "results.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert [r["member"] for r in table] == [r["member"] for r in results]
    columns = list(table[0])
    # the final evaluation's columns first, then the training figures under train_ names
    evaluation = ["eval_return", "eval_return_std", "eval_J_C", "eval_J_C_over_alpha", "eval_episode_length"]
    evaluation += ["eval_violation_rate", "eval_feasible"]
    training = ["train_episode_reward", "train_J_C", "train_feasible", "final_lambda", "env_steps", "status"]
    assert columns == ["member", "group", "label", "kind", "seed", "cost_limit", "lambda_init", "learn_lambda"] + (
        evaluation + training
    )
    for row in results:
        metrics = load_metrics(run_dir / "members" / row["member"])
        tail = max(1, int(np.ceil(sweep.TAIL_FRACTION * cfg.num_iterations)))
        assert row["train_J_C"] == pytest.approx(np.mean(metrics["constraint_estimate"][-tail:]))
        assert row["train_episode_reward"] == pytest.approx(np.mean(metrics["episode_reward"][-tail:]))
        assert row["train_feasible"] == (row["train_J_C"] <= row["cost_limit"])
        assert row["eval_return"] == pytest.approx(metrics[evals.EVAL_RETURN][-1])
        assert row["eval_J_C"] == pytest.approx(metrics[evals.EVAL_J_C][-1])
        assert row["eval_J_C_over_alpha"] == pytest.approx(row["eval_J_C"] / row["cost_limit"])
        assert row["eval_episode_length"] == 1.0
        assert row["eval_feasible"] == (row["eval_J_C"] <= row["cost_limit"])
        assert row["status"] == "ok"
    with open(run_dir / "groups.csv", newline="") as f:
        groups = list(csv.DictReader(f))
    assert [g["label"] for g in groups] == ["RCPO alpha=0.1", "RCPO alpha=0.4", "fixed lambda=0", "fixed lambda=1"]
    assert all(g["seeds"] == "2" for g in groups)
    assert list(groups[0])[6:9] == ["eval_return_mean", "eval_return_std", "eval_J_C_mean"]
    of_first = [r for r in results if r["group"] == "rcpo_alpha0.1"]
    assert float(groups[0]["eval_J_C_mean"]) == pytest.approx(np.mean([r["eval_J_C"] for r in of_first]))
    fraction = np.mean([r["eval_feasible"] for r in of_first])
    assert float(groups[0]["eval_feasible_fraction"]) == pytest.approx(fraction)
    assert "RCPO alpha=0.1" in out and "rcpo_alpha0.4_seed4" in out and "sweep done" in out
    header = next(line for line in out.splitlines() if line.startswith("label"))
    assert header.split()[:4] == ["label", "seeds", "eval_return_mean", "eval_return_std"]
    assert "eval_ columns: the final evaluation, 128 deterministic episodes per member" in out
    progress = [line for line in out.splitlines() if line.startswith("[")]
    assert len(progress) == 2 and "ETA" in progress[0]
    for line in progress:  # each after an evaluation: it leads, the training estimate follows
        assert line.index("eval J_C <= alpha") < line.index("eval return") < line.index("train J_C <= alpha")


def test_member_folders_hold_their_logs_and_the_sweep_its_plots(swept):
    run_dir, cfg, _ = swept
    for member in member_list(run_dir):
        folder = run_dir / "members" / member["name"]
        assert len(read_jsonl(folder / "metrics.jsonl")) == cfg.num_iterations
        assert (folder / "metrics.csv").exists() and (folder / "summary.json").exists()
        assert list((folder / "tensorboard").glob("events.out.tfevents.*"))
        assert json.loads((folder / "member.json").read_text())["name"] == member["name"]
    for name in ("sweep.png", "pareto.png", "eval.png"):
        assert (run_dir / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["members"] == 8 and summary["env_steps_per_second"] > 0


def test_a_member_folder_can_be_evaluated_from_its_checkpoint(swept, capsys):
    from rcpo_jax.host import evaluate

    run_dir, _, _ = swept
    folder = run_dir / "members" / "fixed_lambda1_seed3"
    assert evaluate.main([str(folder), "--episodes", "16"]) == 0
    result = json.loads((folder / "eval.json").read_text())
    assert result["num_episodes"] == 16
    # The bandit: greedy reward a and J_C = a^2.
    assert result["constraint_mean"] == pytest.approx(result["reward_mean"] ** 2, rel=1e-5)


def test_a_sweep_with_learn_lambda_false_has_only_fixed_lambda_members():
    """``--seeds 3 --no-learn-lambda`` is three seeds of the fixed-penalty run at lambda_init
    (it used to run three RCPO members, lambda learned); --fixed-lambda still names the lambdas,
    and --cost-limits (RCPO alphas) is refused."""
    cfg = RCPOConfig(env="bandit", cost="square", learn_lambda=False, lambda_init=0.5, seed=3)
    members = sweep.SweepSpec(num_seeds=2).members(cfg)
    assert [(m.name, m.learn_lambda, m.lambda_init) for m in members] == [
        ("fixed_lambda0.5_seed3", False, 0.5),
        ("fixed_lambda0.5_seed4", False, 0.5),
    ]
    members = sweep.SweepSpec(num_seeds=1, fixed_lambdas=(0.0, 2.0)).members(cfg)
    assert [m.name for m in members] == ["fixed_lambda0_seed3", "fixed_lambda2_seed3"]
    with pytest.raises(ValueError, match=r"^cost_limits \(--cost-limits\): alphas of RCPO members"):
        sweep.SweepSpec(cost_limits=(0.1,)).members(cfg)


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--cost-limits", "0.1,-0.2"], "argument --cost-limits: every alpha must be finite and >= 0, got -0.2"),
        (["--cost-limits", "0.1,abc"], "argument --cost-limits: alpha: expected comma-separated numbers"),
        (["--cost-limits", "0.1,0.1"], "argument --cost-limits: values must be distinct"),
        (["--fixed-lambda", "nan"], "argument --fixed-lambda: every lambda must be finite and >= 0"),
        (["--fixed-lambda", "200"], "fixed_lambdas (--fixed-lambda): every lambda must be in [0, lambda_max=100]"),
        (["--seeds", "0"], "argument --seeds: must be an integer in [1, 10000], got '0'"),
        (["--seeds", "1000000000"], "argument --seeds: must be an integer in [1, 10000], got '1000000000'"),
        (["--seeds", "5000", "--fixed-lambda", "0,1"], "= 15000 runs; at most 10000 run in one sweep"),
        (["--seed", str(2**32 - 2), "--seeds", "3"], "pass 2**32 - 1, the largest seed"),
        (["--no-learn-lambda", "--cost-limits", "0.1,0.2"], "cost_limits (--cost-limits): alphas of RCPO members"),
        (["--seeds", "2", "--resume", "runs/x"], "--resume: not available for sweeps"),
        (["--baselines", "ppo_lag,foo"], "argument --baselines: every rule must be one of pid, paper"),
        (["--baselines", "ppo_lag,ppo_lag"], "argument --baselines: rules must be distinct"),
        (["--baselines", "pid"], "baselines (--baselines): 'pid' is the RCPO members' own rule"),
        (["--no-learn-lambda", "--baselines", "ppo_lag"], "baselines (--baselines): Lagrangian baselines learn lambda"),
    ],
)
def test_bad_sweep_flags_are_refused_before_anything_compiles(flags, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(FLAGS + flags + ["--run-dir", str(tmp_path / "never")])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


BASELINE_FLAGS = [
    *tiny_bandit.BANDIT,
    "--num-timesteps",
    str(12 * tiny_bandit.STEPS_PER_ITERATION),
    "--lambda-lr",
    "0.005",
    "--actor-lr",
    "0.003",
    "--no-normalize-observations",
    "--seed",
    "3",
]


@pytest.fixture(scope="module")
def baselines_sweep(tmp_path_factory):
    """(sweep folder, base config) of 2 seeds x (RCPO + fixed lambda 0 + PPO-Lag + PID-Lag), 12 iterations."""
    run_dir = tmp_path_factory.mktemp("baselines") / "run"
    flags = ["--seeds", "2", "--fixed-lambda", "0", "--baselines", "ppo_lag,pid_lag", "--run-dir", str(run_dir)]
    with contextlib.redirect_stdout(io.StringIO()):
        assert cli.main(BASELINE_FLAGS + flags + ["--log-every", "4", *tiny_bandit.QUIET]) == 0
    return run_dir, RCPOConfig.from_dict(json.loads((run_dir / "config.json").read_text()))


def test_lagrangian_baselines_join_the_sweep_named_as_the_field_names_them(baselines_sweep):
    run_dir, cfg = baselines_sweep
    alpha = f"{cfg.resolved_cost_limit:g}"
    members = member_list(run_dir)
    assert [m["name"] for m in members] == [
        name
        for seed in (3, 4)
        for name in (
            f"rcpo_alpha{alpha}_seed{seed}",
            f"fixed_lambda0_seed{seed}",
            f"ppo_lag_seed{seed}",
            f"pid_lag_seed{seed}",
        )
    ]
    assert [(m["kind"], m["lambda_update"]) for m in members[:4]] == [
        ("rcpo", None),
        ("fixed_lambda", None),
        ("ppo_lag", "ppo_lag"),
        ("pid_lag", "pid_lag"),
    ]
    assert json.loads((run_dir / "sweep.json").read_text())["baselines"] == ["ppo_lag", "pid_lag"]
    member_cfg = RCPOConfig.from_dict(json.loads((run_dir / "members" / "pid_lag_seed4" / "config.json").read_text()))
    assert member_cfg.lambda_update == "pid_lag" and member_cfg.seed == 4 and member_cfg.learn_lambda
    labels = {row["group"]: row["label"] for row in json.loads((run_dir / "results.json").read_text())}
    assert labels["ppo_lag"] == f"PPO-Lag alpha={alpha}" and labels["pid_lag"] == f"PID-Lag alpha={alpha}"
    assert sweep.read_sweep_spec(run_dir).baselines == ("ppo_lag", "pid_lag")


def test_each_baseline_member_is_the_single_run_of_its_rule(baselines_sweep):
    """Members of four kinds (three rules) in one vmapped program: each one's lambda and J_C are
    those of the single run of its own config (its rule, no dispatch)."""
    run_dir, cfg = baselines_sweep
    from rcpo_jax import make_trainer

    trains = {}  # one compiled single run per rule: seed, alpha, lambda_0 and learn_lambda are its arguments
    for member in member_list(run_dir):
        rule = member["lambda_update"] or cfg.lambda_update
        if rule not in trains:
            trains[rule] = jax.jit(make_trainer(cfg.replace(lambda_update=rule)).train)
        _, single = trains[rule](
            jax.random.PRNGKey(member["seed"]), member["cost_limit"], member["lambda_init"], member["learn_lambda"]
        )
        swept_metrics = load_metrics(run_dir / "members" / member["name"])
        for name in ("lagrange_multiplier", "constraint_estimate"):
            np.testing.assert_allclose(
                swept_metrics[name], np.asarray(single[name]), rtol=2e-3, atol=1e-5, err_msg=f"{member['name']}: {name}"
            )
        if member["kind"] in ("ppo_lag", "pid_lag"):
            assert np.ptp(swept_metrics["lagrange_multiplier"]) > 0, f"{member['name']}: lambda never moved"


def test_spec_validation_and_parsing():
    assert sweep.parse_float_list(" 0.1, 0.2 ,", "x") == (0.1, 0.2)
    with pytest.raises(ValueError, match="cost_limits: every alpha must be finite and >= 0"):
        sweep.SweepSpec(cost_limits=(-1.0,))
    for seeds in (0, 10**9):
        with pytest.raises(ValueError, match=r"num_seeds \(--seeds\): must be an integer in \[1, 10000\]"):
            sweep.SweepSpec(num_seeds=seeds)
    assert sweep.tail_mean(np.array([np.nan] * 9 + [2.0])) == 2.0
    assert sweep.tail_mean(np.array([np.nan, np.nan])) is None


def test_the_failure_policy_records_each_member_and_stops_once_all_have_failed():
    """runner.record_failures, shared by a single run (one member) and a sweep."""
    from rcpo_jax.host.hooks import NonFiniteError
    from rcpo_jax.host.runner import record_failures

    ok = {"iteration": 3, "env_steps": 48, "nonfinite_actor_loss": 0.0}
    bad = {**ok, "nonfinite_actor_loss": 1.0}
    failures = [None, None]
    record_failures([[ok], [bad]], failures, ["a", "b"])
    assert failures == [None, "non-finite actor_loss at update 3"]
    with pytest.raises(NonFiniteError, match=r"^non-finite actor_loss at update 3 \(env step 48\) \(every member"):
        record_failures([[bad], [ok]], failures, ["a", "b"])
    single = [None]
    with pytest.raises(NonFiniteError, match=r"^non-finite actor_loss at update 3 \(env step 48\); training stopped"):
        record_failures([[bad]], single)


# ----- checkpoints and --resume of a sweep (docs/runs.md) -----

RESUMABLE = [
    *tiny_bandit.BANDIT,
    "--no-plots",
    "--no-tensorboard",
    "--seeds",
    "2",
    "--fixed-lambda",
    "0",
    "--log-every",
    "2",
]
RUN_ONLY_COLUMNS = ("wall_time", "steps_this_run")  # differ between processes by design


def _sweep_flags(iterations, run_dir, *extra):
    return RESUMABLE + ["--num-timesteps", str(16 * iterations), "--run-dir", str(run_dir), *extra]


def _member_rows(run_dir):
    """{member: its metric rows without the run-only columns}."""
    return {
        m["name"]: [{k: v for k, v in r.items() if k not in RUN_ONLY_COLUMNS} for r in read_jsonl(folder)]
        for m in member_list(run_dir)
        for folder in [run_dir / "members" / m["name"] / "metrics.jsonl"]
    }


def _assert_same_sweep(a, b):
    """Two sweep folders ended alike: stacked state, each member's final checkpoint, rows, results."""
    from rcpo_jax.host import checkpoints

    for folder in [""] + [f"members/{m['name']}" for m in member_list(a)]:
        (_, x), (_, y) = checkpoints.restore_latest(a / folder), checkpoints.restore_latest(b / folder)
        assert jax.tree.structure(x) == jax.tree.structure(y)
        for p, q in zip(jax.tree.leaves(x), jax.tree.leaves(y)):
            np.testing.assert_array_equal(np.asarray(p), np.asarray(q), err_msg=folder)
    assert _member_rows(a) == _member_rows(b)
    assert json.loads((a / "results.json").read_text()) == json.loads((b / "results.json").read_text())


@pytest.fixture(scope="module")
def straight_sweep(tmp_path_factory):
    """A sweep of 2 seeds x (RCPO + lambda 0) for 8 iterations, a checkpoint every 2 (all kept)."""
    run_dir = tmp_path_factory.mktemp("straight_sweep") / "sweep"
    assert cli.main(_sweep_flags(8, run_dir, "--quiet", "--checkpoint-every", "2", "--keep-checkpoints", "10")) == 0
    return run_dir


def test_a_sweep_checkpoints_its_stacked_state_at_the_run_cadence(straight_sweep):
    from rcpo_jax.host import checkpoints

    assert checkpoints.list_checkpoints(straight_sweep) == [2, 4, 6, 8]
    meta = checkpoints.read_meta(checkpoints.checkpoint_dir(straight_sweep) / "4")
    assert meta["members"] == [m["name"] for m in member_list(straight_sweep)] and meta["failures"] == [None] * 4
    assert meta["run_options"]["checkpoint_every"] == 2 and meta["run_options"]["log_every"] == 2
    _, state = checkpoints.restore(straight_sweep, step=4)
    assert state.iteration.tolist() == [4] * 4
    with pytest.raises(checkpoints.CheckpointError, match="a sweep's, of 4 members"):
        checkpoints.load_policy(straight_sweep)


def test_a_resumed_sweep_ends_bit_identical_to_the_uninterrupted_one(straight_sweep, tmp_path, capsys):
    """Stopped at iteration 4, twice: a sweep run to 4 and --resume'd to 8 (another --log-every),
    and a copy of the straight sweep with its checkpoints after 4 and its members' final ones
    removed (rows 5 to 8 logged already, dropped on resume): both end as the straight one."""
    from rcpo_jax.host import checkpoints

    half = tmp_path / "half"
    assert cli.main(_sweep_flags(4, half, "--quiet", "--checkpoint-every", "2", "--keep-checkpoints", "10")) == 0
    assert checkpoints.list_checkpoints(half) == [2, 4]
    assert cli.main(["--resume", str(half), "--num-timesteps", str(16 * 8), "--log-every", "4", "--quiet"]) == 0
    assert "resuming" in capsys.readouterr().out
    _assert_same_sweep(straight_sweep, half)
    copy = tmp_path / "copy"
    shutil.copytree(straight_sweep, copy)
    for step in (6, 8):
        shutil.rmtree(checkpoints.checkpoint_dir(copy) / str(step))
    for m in member_list(copy):
        shutil.rmtree(copy / "members" / m["name"] / "checkpoints")
    assert cli.main(["--resume", str(copy), "--quiet"]) == 0
    _assert_same_sweep(straight_sweep, copy)
    assert [r["iteration"] for r in read_jsonl(copy / "members" / "fixed_lambda0_seed0" / "metrics.jsonl")] == list(
        range(1, 9)
    )


@pytest.mark.slow  # the plain sweep's resume stays in the fast suite
def test_a_sweep_with_lagrangian_baselines_resumes_bit_identical(tmp_path, capsys):
    """The members of several rules checkpoint as one stacked state (each member's rule_index in
    it) and a --resume'd sweep goes on with each member's own rule."""
    from rcpo_jax.host import checkpoints

    extra = ("--quiet", "--checkpoint-every", "2", "--baselines", "ppo_lag,pid_lag")
    straight, half = tmp_path / "straight", tmp_path / "half"
    assert cli.main(_sweep_flags(6, straight, *extra)) == 0
    assert cli.main(_sweep_flags(2, half, *extra)) == 0
    _, state = checkpoints.restore(half)
    assert state.multiplier.rule_index.tolist() == [0, 0, 1, 2] * 2
    assert cli.main(["--resume", str(half), "--num-timesteps", str(16 * 6), "--quiet"]) == 0
    assert "resuming" in capsys.readouterr().out
    _assert_same_sweep(straight, half)


LAUNCHER = [sys.executable, str(pathlib.Path(__file__).resolve().parent / "fault_envs.py"), "train"]


def _start_long_sweep(run_dir, *flags):
    """A sweep of 10,000 iterations as a process (``fault_envs.py train``)."""
    argv = [*LAUNCHER, *_sweep_flags(10000, run_dir, "--log-every", "1", "--num-evals", "0", *flags)]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _resume_to_the_end(run_dir, more=3):
    """--resume of ``run_dir`` for ``more`` iterations past its checkpoint: it finishes, one row per
    iteration in every member's log, its results and a checkpoint at the end."""
    from rcpo_jax.host import checkpoints

    last = checkpoints.list_checkpoints(run_dir)[-1]
    assert cli.main(["--resume", str(run_dir), "--num-timesteps", str(16 * (last + more)), "--quiet"]) == 0
    for rows in _member_rows(run_dir).values():
        assert [r["iteration"] for r in rows] == list(range(1, last + more + 1))
    assert checkpoints.list_checkpoints(run_dir)[-1] == last + more
    assert len(json.loads((run_dir / "results.json").read_text())) == 4


@pytest.mark.slow  # the sweep killed with kill -9 stays in the fast suite, and a single run's SIGTERM (test_faults)
def test_a_sweep_stopped_by_sigterm_checkpoints_then_resumes_and_finishes(tmp_path):
    from rcpo_jax.host import checkpoints

    run_dir = tmp_path / "sweep"
    process = _start_long_sweep(run_dir, "--progress", "lines", "--checkpoint-every", "1000")
    for line in process.stdout:
        if line.startswith("[") and "steps" in line:
            break
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 128 + signal.SIGTERM, err
    line = err.strip()
    assert line.startswith("rcpo-train: interrupted by SIGTERM after iteration ") and "\n" not in line, err
    assert f"continue with: rcpo-train --resume {run_dir}" in line
    stopped = int(line.split("after iteration ")[1].split(";")[0])
    assert checkpoints.list_checkpoints(run_dir) == [stopped]
    _resume_to_the_end(run_dir)


def test_a_sweep_killed_with_kill_9_resumes_and_finishes(tmp_path):
    run_dir = tmp_path / "sweep"
    process = _start_long_sweep(run_dir, "--quiet", "--checkpoint-every", "2")
    log = run_dir / "members" / "fixed_lambda0_seed0" / "metrics.jsonl"
    try:
        deadline = time.monotonic() + 240
        while (not log.exists() or len(log.read_text().splitlines()) < 5) and process.poll() is None:
            assert time.monotonic() < deadline, "the sweep never started training"
            time.sleep(0.01)
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    assert process.returncode == -signal.SIGKILL
    _resume_to_the_end(run_dir)
