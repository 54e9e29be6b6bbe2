"""bench/compare.py: the comparison command end to end on the tiny bandit (RCPO and fixed-lambda
members, Brax's own ``ppo.train``, a variant), each member's evaluation against an independent
``evaluate_policy``, the summary's rules on hand-made rows, the files, the deadline cuts and the
refusals before anything compiles."""

import csv
import io
import json
import math
import time

import jax
import numpy as np
import pytest

import tiny_bandit
from bench import compare
from rcpo_jax import evaluate_policy, make_policy

ITERATIONS = 4
EPISODES = 16
STEPS = ITERATIONS * tiny_bandit.STEPS_PER_ITERATION


@pytest.fixture(scope="module")
def preset(tmp_path_factory):
    """The tiny bandit of ``ITERATIONS`` iterations as a preset file."""
    path = tmp_path_factory.mktemp("preset") / "tiny.json"
    path.write_text(tiny_bandit.config(ITERATIONS).to_json())
    return path


def _argv(preset, out, *extra):
    return [
        "--preset",
        str(preset),
        "--seeds",
        "2",
        "--fixed-lambda",
        "0,1",
        "--eval-episodes",
        str(EPISODES),
        "--out",
        str(out),
        *extra,
    ]


@pytest.fixture(scope="module")
def run(preset, tmp_path_factory):
    """The whole command once: 2 seeds x (RCPO + lambda 0, 1), Brax PPO, a variant."""
    out = tmp_path_factory.mktemp("compare")
    argv = _argv(preset, out, "--brax-ppo", "--brax-num-evals", "3", "--variant", "fast=actor_lr=0.0009")
    stream = io.StringIO()
    start = time.perf_counter()
    report = compare.run_command(argv, stream)
    return dict(report=report, text=stream.getvalue(), out=out, seconds=time.perf_counter() - start)


def test_every_member_and_the_brax_row_appear(run):
    report = run["report"]
    alpha = report.plan.alpha
    rows = {r["member"]: r for r in report.doc["rows"]}
    expected = {f"rcpo_alpha{alpha:g}_seed{s}" for s in (0, 1)}
    expected |= {f"fixed_lambda{lam}_seed{s}" for lam in (0, 1) for s in (0, 1)}
    expected |= {"brax_ppo_seed0", "fast_fixed_lambda0_seed0"}
    assert set(rows) == expected
    assert [r.status for r in report.results] == ["ok", "ok", "ok"]
    assert rows["brax_ppo_seed0"]["kind"] == "brax_ppo" and rows["brax_ppo_seed0"]["final_lambda"] is None
    assert rows["fast_fixed_lambda0_seed0"]["kind"] == "fast"
    assert rows["fixed_lambda1_seed1"]["final_lambda"] == 1.0  # held
    assert {r["env_steps"] for m, r in rows.items() if m != "brax_ppo_seed0"} == {STEPS}
    assert rows["brax_ppo_seed0"]["env_steps"] >= STEPS
    assert all(r["eval_episodes"] == EPISODES for r in rows.values())
    # the variant trains at its own rate, so its policy differs from the lambda-0 member's
    assert rows["fast_fixed_lambda0_seed0"]["return_mean"] != rows["fixed_lambda0_seed0"]["return_mean"]


def test_a_members_evaluation_is_evaluate_policy_of_its_state(run):
    report = run["report"]
    cfg, key = report.plan.cfg, jax.random.PRNGKey(report.plan.eval_seed)
    sweep = report.results[0]
    for index, row in enumerate(sweep.rows):
        member_state = jax.tree.map(lambda x: x[index], sweep.state)
        alone = evaluate_policy(cfg, make_policy(cfg, member_state), EPISODES, key)
        assert row["return_mean"] == pytest.approx(alone["reward_mean"], rel=1e-5, abs=1e-8), row["member"]
        assert row["J_C"] == pytest.approx(alone["constraint_mean"], rel=1e-5, abs=1e-8), row["member"]
        assert row["ep_length"] == alone["length_mean"]
        assert row["feasible"] == alone["feasible"]
        # the sampling policy it trained, on the same episodes
        drawn = evaluate_policy(cfg, make_policy(cfg, member_state, deterministic=False), EPISODES, key)
        assert row["sampled_return_mean"] == pytest.approx(drawn["reward_mean"], rel=1e-5, abs=1e-8), row["member"]
        assert row["sampled_J_C"] == pytest.approx(drawn["constraint_mean"], rel=1e-5, abs=1e-8), row["member"]
        assert row["sampled_return_mean"] != row["return_mean"]


def test_each_member_keeps_a_training_curve_point_per_chunk(run):
    sweep = run["report"].results[0]
    curves = sweep.info["train_curves"]
    assert set(curves) == set(sweep.info["members"])
    chunks = -(-sweep.info["iterations_done"] // sweep.info["chunk_iterations"])
    for member, points in curves.items():
        assert len(points) == chunks, member
        assert all(set(compare.CURVE_KEYS) <= set(p) for p in points), member
        steps = [p["env_steps"] for p in points]
        assert steps == sorted(steps) and steps[-1] == STEPS, member
        assert all(np.isfinite(p["entropy"]) for p in points), member


def test_the_json_keeps_both_policies_episodes_behind_the_rows(run):
    sweep = run["report"].results[0]
    for row in sweep.rows:
        played, drawn = sweep.info["episodes"][row["member"]], sweep.info["sampled_episodes"][row["member"]]
        assert len(drawn["reward"]) == EPISODES
        assert np.mean(played["reward"]) == pytest.approx(row["return_mean"])
        assert np.mean(drawn["reward"]) == pytest.approx(row["sampled_return_mean"])
        assert np.mean(drawn["cost_sum"]) == pytest.approx(row["sampled_ep_cost"])


def test_brax_ppo_is_evaluated_on_our_env_as_our_members_are(run):
    report = run["report"]
    brax = report.results[1]
    make_inference, params = brax.policy
    inference = make_inference(params, deterministic=True)
    alone = evaluate_policy(
        report.plan.cfg, lambda obs, key: inference(obs, key)[0], EPISODES, jax.random.PRNGKey(report.plan.eval_seed)
    )
    row = brax.rows[0]
    assert row["return_mean"] == pytest.approx(alone["reward_mean"], rel=1e-5, abs=1e-8)
    assert row["J_C"] == pytest.approx(alone["constraint_mean"], rel=1e-5, abs=1e-8)
    # its sampling policy on the same episodes, as our members' sampled_ figures
    sampling = make_inference(params, deterministic=False)
    drawn = evaluate_policy(
        report.plan.cfg, lambda obs, key: sampling(obs, key)[0], EPISODES, jax.random.PRNGKey(report.plan.eval_seed)
    )
    assert row["sampled_return_mean"] == pytest.approx(drawn["reward_mean"], rel=1e-5, abs=1e-8)
    assert row["sampled_J_C"] == pytest.approx(drawn["constraint_mean"], rel=1e-5, abs=1e-8)
    assert row["sampled_return_mean"] != row["return_mean"]
    assert np.mean(brax.info["sampled_episodes"][row["member"]]["reward"]) == pytest.approx(row["sampled_return_mean"])
    # Brax's own deterministic evaluation of the same policy (the bandit's resets are all alike)
    assert row["brax_eval_return"] == pytest.approx(row["return_mean"], rel=1e-4)
    progress = brax.info["brax_progress"]
    assert [r["step"] for r in progress][0] == 0 and progress[-1]["step"] == row["env_steps"]
    assert "eval/episode_cost" in progress[-1]  # our cost, a metric of the env Brax trained on


def test_the_files_and_the_markdown_printed_last(run):
    out, report = run["out"], run["report"]
    doc = json.loads((out / "compare.json").read_text())
    assert doc["meta"]["card"] == "cpu" and doc["meta"]["date_utc"]
    assert {"jax", "brax", "mujoco"} <= set(doc["meta"]["versions"])
    assert doc["meta"]["command"].startswith("python -m bench.compare --preset ")
    assert len(doc["rows"]) == 8 and [p["status"] for p in doc["parts"]] == ["ok", "ok", "ok"]
    assert doc["brax"]["mapping"]["num_updates_per_batch"] == "2 (num_epochs)"
    assert set(doc["parts"][0]["info"]["episodes"]["fixed_lambda0_seed0"]) >= {"reward", "constraint", "length"}
    with open(out / "compare.csv") as f:
        assert [r["member"] for r in csv.DictReader(f)] == [r["member"] for r in doc["rows"]]
    md = (out / "compare.md").read_text()
    assert md == report.markdown
    assert run["text"].rstrip().endswith(md.rstrip())
    assert "- card: cpu" in md and doc["meta"]["command"] in md
    assert md.count("| bandit/square |") == 8 and "## Summary: bandit/square" in md
    assert "fixed lambda 0 return / Brax PPO return" in md
    assert "- brax_ppo_seed0: Brax's own eval/episode_reward " in md and " at 0, " in md
    print(f"tiny end-to-end compare: {run['seconds']:.1f}s")


def _rows(alpha=1.0):
    """Hand-made rows: 3 RCPO seeds, fixed lambdas 0, 1 (2 seeds), 3, Brax PPO and a variant."""

    def row(member, kind, seed, ret, jc, length=100.0, lam=None, learned=False):
        return dict(
            task="t/c",
            member=member,
            kind=kind,
            seed=seed,
            return_mean=ret,
            J_C=jc,
            J_C_over_alpha=jc / alpha,
            ep_length=length,
            lambda_init=lam,
            learn_lambda=learned,
        )

    return [
        row("rcpo_seed0", "rcpo", 0, 7.0, 0.85, length=50.0, lam=0.0, learned=True),  # the band's lower edge
        row("rcpo_seed1", "rcpo", 1, 3.5, 0.84, lam=0.0, learned=True),  # below it
        row("rcpo_seed2", "rcpo", 2, 14.0, 1.01, lam=0.0, learned=True),  # infeasible
        row("fixed_lambda0_seed0", "fixed_lambda", 0, 10.0, 2.0, lam=0.0),  # infeasible, best return
        row("fixed_lambda1_seed0", "fixed_lambda", 0, 6.0, 0.95, lam=1.0),
        row("fixed_lambda1_seed1", "fixed_lambda", 1, 7.0, 1.0, lam=1.0),  # J_C = alpha: feasible, the best
        row("fixed_lambda3_seed0", "fixed_lambda", 0, 4.0, 0.3, lam=3.0),
        row("brax_ppo_seed0", "brax_ppo", 0, 12.0, 2.2),
        row("v_fixed_lambda0_seed0", "v", 0, 6.0, 1.5, lam=0.0),
    ]


def test_the_summary_rules_on_hand_made_rows():
    summary = compare.summarize(_rows(), alpha=1.0)
    assert [s["in_band"] for s in summary["rcpo"]] == [True, False, False]
    assert summary["rcpo_in_band"] == "1/3"
    best = summary["best_fixed_lambda"]
    assert best["member"] == "fixed_lambda1_seed1" and best["lambda"] == 1.0
    assert best["rcpo_return_over_it"] == pytest.approx([1.0, 0.5, 2.0])
    assert best["rcpo_return_over_it_mean"] == pytest.approx((7.0 + 3.5 + 14.0) / 3 / 7.0)
    assert best["rcpo_length_over_it"] == pytest.approx([0.5, 1.0, 1.0])
    setting = summary["best_fixed_lambda_setting"]  # lambda 1: mean J_C 0.975, return 6.5; lambda 3: 4
    assert setting["lambda"] == 1.0 and setting["return_mean"] == pytest.approx(6.5)
    assert summary["fixed_lambda0_over_brax_ppo"] == pytest.approx(10.0 / 12.0)
    (variant,) = summary["variants"]
    assert variant["kind"] == "v" and variant["lambda"] == 0.0
    assert variant["over_brax_ppo"] == pytest.approx(0.5) and variant["over_main_sweep"] == pytest.approx(0.6)
    assert any("NOT in" in line for line in compare.summary_lines(summary))


def test_the_summary_of_a_sampling_config_judges_the_sampled_figures():
    """Each row's sampled_ figures, as the mode's in the hand-made rows but every RCPO seed in
    the band and Brax PPO's sampled return twice its mode's: the sampled summary says so and
    names its policy."""
    rows = [
        {
            **r,
            "sampled_J_C": 0.9 if r["kind"] == "rcpo" else r["J_C"],
            "sampled_return_mean": r["return_mean"] * (2 if r["kind"] == "brax_ppo" else 1),
        }
        for r in _rows()
    ]
    rows = [{**r, "sampled_J_C_over_alpha": r["sampled_J_C"]} for r in rows]
    mode, sampled = compare.summarize(rows, alpha=1.0), compare.summarize(rows, alpha=1.0, sampled=True)
    assert (mode["policy"], mode["rcpo_in_band"]) == ("deterministic", "1/3")
    assert (sampled["policy"], sampled["rcpo_in_band"]) == ("stochastic", "3/3")
    assert mode["fixed_lambda0_over_brax_ppo"] == pytest.approx(10.0 / 12.0)
    assert sampled["fixed_lambda0_over_brax_ppo"] == pytest.approx(10.0 / 24.0)
    assert [s["J_C"] for s in sampled["rcpo"]] == [0.9] * 3 and rows[0]["J_C"] == 0.85  # the rows stay
    assert "judged on the stochastic policy" in compare.summary_lines(sampled)[0]


def test_the_summary_without_a_feasible_fixed_lambda_or_brax():
    rows = [r for r in _rows() if r["kind"] != "brax_ppo"]
    summary = compare.summarize(rows, alpha=0.1)
    assert summary["best_fixed_lambda"] is None and summary["best_fixed_lambda_setting"] is None
    assert summary["fixed_lambda0_over_brax_ppo"] is None
    assert any("none" in line for line in compare.summary_lines(summary))


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--preset", "no_such_preset"], "not found; available"),
        (["--fixed-lambda", "0,x"], "--fixed-lambda: expected comma-separated numbers"),
        (["--fixed-lambda", "-1"], "every lambda must be finite and >= 0"),
        (["--fixed-lambda", "1,1"], "values must be distinct"),
        (["--override", "critic_lr"], "--override: expected FIELD=JSON"),
        (["--override", "critic_lr=fast"], "is not a JSON value"),
        (["--override", "no_such_field=1"], "unknown config field"),
        (["--variant", "bad name=critic_lr=1e-4"], "--variant: expected NAME=OVERRIDES"),
        (["--variant", 'v={"env": "hopper"}'], "define the task"),
        (["--brax-ppo", "--brax-keyword", "no_such_keyword=1"], "not a keyword of brax's ppo.train"),
        (["--seeds", "0"], "nothing to train"),
    ],
)
def test_bad_input_is_one_clear_error_before_anything_compiles(monkeypatch, capsys, tmp_path, argv, message):
    def compiled(*args, **kwargs):
        raise AssertionError("trained before the input was checked")

    monkeypatch.setattr(compare, "make_trainer", compiled)
    monkeypatch.setattr(compare, "run_plan", compiled)
    with pytest.raises(SystemExit) as stop:
        compare.main([*argv, "--out", str(tmp_path / "out")])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("compare.py: error: ") and message in err[-1]
    assert not (tmp_path / "out").exists()


def test_variants_in_both_forms():
    assert compare.parse_variant('a={"critic_lr": 3e-4}') == ("a", {"critic_lr": 3e-4})
    name, overrides = compare.parse_variant('b-2=critic_lr=3e-4,policy_hidden_sizes=[64, 64],critic_dtype="bfloat16"')
    assert name == "b-2" and overrides == dict(critic_lr=3e-4, policy_hidden_sizes=[64, 64], critic_dtype="bfloat16")
    for bad in ("c=", "rcpo=critic_lr=1", "d=critic_lr=1;x", "e=critic_lr", 'f=["critic_lr"]'):
        with pytest.raises(ValueError, match="--variant"):
            compare.parse_variant(bad)


def test_deadlines_share_what_is_left_of_the_budget():
    assert compare.part_deadline(10.0, 0.0, 0.0, 0.0, 3) == math.inf
    assert compare.part_deadline(10.0, 0.0, 0.0, 100.0, 3) == 110.0
    assert compare.part_deadline(0.0, 0.0, 300.0, 0.0, 3) == 100.0  # an even share
    assert compare.part_deadline(200.0, 0.0, 300.0, 0.0, 2) == 250.0  # of what is left
    assert compare.part_deadline(200.0, 0.0, 300.0, 20.0, 2) == 220.0  # the part cap is lower
    assert compare.part_deadline(400.0, 0.0, 300.0, 0.0, 1) == 400.0  # spent
    assert compare.keep_training(0.0, 10.0, 6.0, 4.0) and not compare.keep_training(0.0, 10.0, 6.0, 4.5)


def test_the_evaluation_reserve_is_no_faster_per_step_than_training():
    # 3 members x 64 episodes of 1,000 steps after training at 30k env steps/s, 0.1 s per step:
    # the small batch takes 1,000 x 0.1 s, not 192k / 30k
    assert compare.eval_reserve_s(192_000, 30_000.0, 1000, 0.1) == pytest.approx(100.0)
    assert compare.eval_reserve_s(192_000, 1_000.0, 1000, 0.1) == pytest.approx(192.0)  # bandwidth bound


def test_a_part_past_its_deadline_stops_after_one_chunk_or_epoch(preset, tmp_path):
    argv = _argv(preset, tmp_path, "--seeds", "1", "--fixed-lambda", "", "--log-every", "1", "--brax-ppo")
    argv += ["--brax-num-evals", "3"]
    plan = compare.make_plan(compare.build_parser().parse_args(argv), argv)
    sweep, brax = plan.parts
    ours = compare.train_members(sweep, plan, deadline=0.0, say=lambda text: None)
    assert ours.status == f"cut at iteration 1 of {ITERATIONS} (deadline)"
    assert ours.rows[0]["env_steps"] == tiny_bandit.STEPS_PER_ITERATION and ours.rows[0]["status"] == "cut"
    theirs = compare.train_brax(brax, plan, deadline=0.0, say=lambda text: None)
    assert theirs.status.startswith("cut at step 32 of 64")  # two epochs of 32 steps, stopped after one
    assert theirs.rows[0]["env_steps"] == 32 and math.isfinite(theirs.rows[0]["return_mean"])


def test_brax_settings_are_our_configs():
    cfg = tiny_bandit.config(ITERATIONS, discount=0.9, clip_epsilon=0.2, target_kl=0.02)
    brax = compare.brax_settings(cfg, num_evals=3, eval_episodes=EPISODES)
    kw = brax["keywords"]
    assert kw["num_updates_per_batch"] == cfg.num_epochs and kw["num_minibatches"] == cfg.num_minibatches
    assert kw["discounting"] == 0.9 and kw["clipping_epsilon"] == 0.2 and kw["learning_rate"] == cfg.actor_lr
    assert kw["learning_rate_schedule"] == "ADAPTIVE_KL" and kw["desired_kl"] == 0.02
    assert kw["network_factory"].keywords == dict(policy_hidden_layer_sizes=(8,), value_hidden_layer_sizes=(8,))
    assert kw["num_timesteps"] == STEPS and kw["num_eval_envs"] == EPISODES and kw["deterministic_eval"] is True
    assert any("bootstrap_on_timeout=False kept" in note for note in brax["notes"])
    aligned = compare.brax_settings(cfg, 3, EPISODES, {"bootstrap_on_timeout": True})
    assert aligned["keywords"]["bootstrap_on_timeout"] is True
    assert not any("bootstrap_on_timeout" in note for note in aligned["notes"])
    decaying = {"init": 5e-4, "kind": "inverse_power", "tau": 1000.0}
    scheduled = compare.brax_settings(tiny_bandit.config(ITERATIONS, actor_lr=decaying), 3, 8)
    assert scheduled["keywords"]["learning_rate"] == 5e-4
    assert any("actor_lr is the schedule" in note for note in scheduled["notes"])


def test_the_lagrangian_baselines_join_the_main_sweep_and_the_summary(preset, tmp_path):
    """``--baselines``: PPO-Lag and PID-Lag members beside RCPO's in the one vmapped sweep, each
    evaluated as RCPO's members are, and summarised on RCPO's terms."""
    argv = _argv(preset, tmp_path / "out", "--seeds", "1", "--fixed-lambda", "0", "--baselines", "ppo_lag,pid_lag")
    report = compare.run_command(argv, io.StringIO())
    sweep = report.results[0]
    cfg, key = report.plan.cfg, jax.random.PRNGKey(report.plan.eval_seed)
    rows = {r["member"]: r for r in sweep.rows}
    names = ("rcpo_alpha0.25_seed0", "fixed_lambda0_seed0", "ppo_lag_seed0", "pid_lag_seed0")
    assert set(rows) == set(names)
    assert (rows["ppo_lag_seed0"]["kind"], rows["pid_lag_seed0"]["kind"]) == ("ppo_lag", "pid_lag")
    for index, name in enumerate(names):
        learner = jax.tree.map(lambda x: x[index], sweep.state.learner)
        alone = evaluate_policy(cfg, make_policy(cfg, learner), EPISODES, key)
        # float32 sums over episodes of rewards near +-0.5 whose mean is near 0: abs tolerance
        assert rows[name]["return_mean"] == pytest.approx(alone["reward_mean"], abs=1e-6)
    # each member ran its own rule: the baselines' lambdas differ from RCPO's and from each other
    lambdas = {name: rows[name]["final_lambda"] for name in names}
    assert len({lambdas[n] for n in ("rcpo_alpha0.25_seed0", "ppo_lag_seed0", "pid_lag_seed0")}) == 3
    summary = compare.summarize(sweep.rows, alpha=cfg.resolved_cost_limit)
    assert [b["label"] for b in summary["baselines"]] == ["PPO-Lag", "PID-Lag"]
    assert summary["variants"] == []
    assert any(line.startswith("- PPO-Lag: seeds in the band") for line in compare.summary_lines(summary))


def test_the_commit_line_marks_changed_tracked_files_not_untracked_ones(tmp_path, monkeypatch):
    import subprocess

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("add", "code.py")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "c")
    monkeypatch.setattr(compare, "REPO", str(tmp_path))
    clean = compare._commit()
    (tmp_path / "wheel.whl").write_text("carried\n")
    assert compare._commit() == clean and "uncommitted" not in clean
    (tmp_path / "code.py").write_text("x = 2\n")
    assert compare._commit() == clean + " (uncommitted changes)"
