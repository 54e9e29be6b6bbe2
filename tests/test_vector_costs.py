"""Several constraints at once (K costs, one lambda each) on ``PairBandit``: reward a_0 + a_1,
costs a_0^2 and a_1^2, whose constrained optimum is known: a*_i = sqrt(alpha_i) and the KKT
multipliers lambda*_i = 1 / (2 sqrt(alpha_i)) (``envs.tiny.pair_bandit_optimum``)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rcpo_jax
from rcpo_jax import RCPOConfig
from rcpo_jax.core.presets import load_preset
from rcpo_jax.core.train import PER_CONSTRAINT_METRICS
from rcpo_jax.envs import finite_cmdp, make
from rcpo_jax.envs.tiny import pair_bandit_optimum
import tiny_bandit

ALPHAS = (0.25, 0.09)
COSTS = "square0,square1"


def pair_config(iterations=1500, **changes):
    """The ``bandit_square`` preset's sizes and rates on the pair bandit with both costs."""
    values = dict(
        load_preset("bandit_square"), env="bandit_pair", cost=COSTS, cost_limit=ALPHAS, num_timesteps=256 * iterations
    )
    return RCPOConfig(**{**values, **changes})


def test_the_env_writes_a_cost_vector_and_one_cost_stays_a_scalar():
    env = make("bandit_pair", cost=COSTS)
    state = env.reset(jax.random.PRNGKey(0))
    assert state.info["cost"].shape == (2,)
    after = env.step(state, jnp.asarray([0.5, -0.2]))
    np.testing.assert_allclose(np.asarray(after.info["cost"]), [0.25, 0.04], rtol=1e-6)
    assert float(after.reward) == pytest.approx(0.3)
    assert make("bandit_pair", cost="square1").step(state, jnp.asarray([0.5, -0.2])).info["cost"].shape == ()


def test_the_config_takes_one_limit_and_kind_per_cost_from_the_registry():
    cfg = RCPOConfig(env="bandit_pair", cost=COSTS)
    assert cfg.costs == ("square0", "square1") and cfg.num_constraints == 2 and cfg.num_critics == 3
    assert cfg.resolved_cost_limit == ALPHAS and cfg.resolved_constraints == ("mean", "mean")
    assert RCPOConfig(env="ant", cost="torque,velocity").resolved_constraint == "mean,sum"
    assert RCPOConfig(env="bandit_pair", cost="square0", cost_limit=[0.3]).cost_limit == 0.3
    assert RCPOConfig.from_dict(cfg.replace(cost_limit=[0.2, 0.1]).to_dict()).cost_limit == (0.2, 0.1)


@pytest.mark.parametrize(
    "changes,message",
    [
        (dict(cost_limit=0.25), r"^cost_limit: must be 2 values, one per cost"),
        (dict(cost_limit=(0.25, 0.1, 0.1)), r"^cost_limit: must be 2 values"),
        (dict(cost_limit=(0.25, -0.1)), r"^cost_limit\[1\]: must be >= 0"),
        (dict(cost="square0,square0"), r"^cost: must be a cost name, or 2 to 16 distinct"),
        (dict(cost="square0,"), r"^cost: must be a cost name"),
        (dict(cost="square0,nope", cost_limit=None), r"^cost: must be one of"),
        (dict(constraint="mean,sum,sum"), r"^constraint: must be one kind for every cost or 2"),
        (dict(constraint="mean,often"), r"^constraint: must be one of"),
    ],
)
def test_bad_constraints_are_refused_naming_the_field(changes, message):
    with pytest.raises(ValueError, match=message):
        pair_config(**changes)


# the fast suite runs the default and a raw-units rule; each rule's update has NumPy tests (test_lagrange.py)
@pytest.mark.parametrize(
    "update", ["pid", "ppo_lag", *(pytest.param(u, marks=pytest.mark.slow) for u in ("paper", "normalized", "pid_lag"))]
)
def test_a_few_iterations_give_one_lambda_and_one_estimate_per_constraint(update):
    """Every rule runs K = 2 constraints: ``[K]`` lambdas and alphas in the state, the
    per-constraint metrics ``[iterations, K]``, the others ``[iterations]``."""
    cfg = pair_config(iterations=3, lambda_update=update)
    state, metrics = jax.jit(rcpo_jax.make_train(cfg))(jax.random.PRNGKey(0))
    assert state.multiplier.value.shape == (2,) and state.multiplier.learn_lambda.shape == ()
    np.testing.assert_allclose(np.asarray(state.multiplier.cost_limit), ALPHAS, rtol=1e-6)
    for name in PER_CONSTRAINT_METRICS:
        assert metrics[name].shape == (3, 2), name
    assert metrics["episode_reward"].shape == (3,) and metrics["critic_loss"].shape == (3,)
    assert np.all(np.isfinite(np.asarray(metrics["lagrange_multiplier"])))
    assert bool(np.all(np.asarray(metrics["update_ok"]) > 0))


@pytest.mark.parametrize(
    "changes",
    [dict(critic="penalized"), dict(constraint_estimator="episodes"), dict(advantage_refresh="iteration")],
    ids=["penalized", "episodes", "iteration"],
)
def test_the_penalized_critic_episode_estimates_and_iteration_gae_take_several_costs(changes):
    """r - sum_i lambda_i c_i for the one penalized critic; J_C_i of the completed episodes."""
    cfg = pair_config(iterations=3, **changes)
    state, metrics = jax.jit(rcpo_jax.make_train(cfg))(jax.random.PRNGKey(1))
    assert metrics["constraint_estimate"].shape == (3, 2)
    assert np.all(np.isfinite(np.asarray(metrics["constraint_estimate"])))
    assert bool(np.all(np.asarray(metrics["update_ok"]) > 0))


SEEDS = 8


@pytest.mark.slow
def test_two_constraints_converge_to_the_closed_form_optimum_over_seeds():
    """RCPO (the default "pid" update) with two lambdas, over 8 seeds in one jit: each lambda's
    tail mean near its KKT multiplier (1 and 5/3), each exact J_C_i near alpha_i, each greedy
    action near sqrt(alpha_i). The bounds follow the spread measured over 16 seeds: lambda
    medians 1.03 and 1.70 (spread 0.24 and 0.64), J_C / alpha medians 1.00 and 0.96, 15 and 13
    of 16 seeds within 20% of alpha, greedy medians 0.500 and 0.294."""
    cfg = pair_config()
    states, metrics = jax.jit(jax.vmap(rcpo_jax.make_train(cfg)))(jax.random.split(jax.random.PRNGKey(0), SEEDS))
    optimum = pair_bandit_optimum(ALPHAS)
    tail = cfg.num_iterations // 10
    lambda_tails = np.mean(np.asarray(metrics["lagrange_multiplier"])[:, -tail:], axis=1)  # [S, K]
    trainer = rcpo_jax.make_trainer(cfg)
    costs, actions = [], []
    for seed in range(SEEDS):
        params = jax.tree.map(lambda x: x[seed], states.learner.actor_params)
        dist = trainer.networks.distribution.create_dist(trainer.networks.actor.apply(params, jnp.ones((1, 1))))
        loc, scale = np.asarray(dist.loc[0], np.float64), np.asarray(dist.scale[0], np.float64)
        costs.append([finite_cmdp.tanh_gaussian_expectation(np.square, loc[i], scale[i]) for i in range(2)])
        actions.append(np.tanh(loc))
    relative_costs, actions = np.array(costs) / np.array(ALPHAS), np.array(actions)
    for i in range(2):
        lam = np.median(lambda_tails[:, i])
        assert abs(lam / optimum["multiplier"][i] - 1.0) < 0.2, f"lambda_{i} tails {lambda_tails[:, i]}"
        assert 0.85 <= np.median(relative_costs[:, i]) <= 1.15, f"J_C_{i} / alpha_{i} {relative_costs[:, i]}"
        on_limit = np.sum(np.abs(relative_costs[:, i] - 1.0) <= 0.2)
        assert on_limit >= 5, f"{on_limit} of {SEEDS} seeds within 20% of alpha_{i}: {relative_costs[:, i]}"
        assert abs(np.median(actions[:, i]) - optimum["action"][i]) < 0.05, f"greedy a_{i} {actions[:, i]}"


PAIR_FLAGS = [
    "--env",
    "bandit_pair",
    "--cost",
    COSTS,
    "--cost-limit",
    "0.25,0.09",
    *tiny_bandit.SIZES[2:],  # the tiny bandit's sizes, without its --cost
    "--num-timesteps",
    "64",
]


def test_the_command_logs_reports_and_plots_each_constraint(tmp_path, capsys):
    """rcpo-train with two costs: J_C_i and lambda_i of each constraint in the progress line,
    metrics.csv and summary.json (the final evaluation's J_C_i against alpha_i), a plot each."""
    from rcpo_jax.host import cli

    run_dir = tmp_path / "run"
    flags = [*PAIR_FLAGS, "--num-evals", "1", "--run-dir", str(run_dir), "--progress", "lines", "--no-tensorboard"]
    assert cli.main(flags + ["--checkpoint-every", "0"]) == 0
    out = capsys.readouterr().out
    assert "alpha=(0.25, 0.09) (mean,mean)" in out
    assert "square0: J_C" in out and "square1: J_C" in out and "square1 J_C" in out.splitlines()[-1]
    header = (run_dir / "metrics.csv").read_text().splitlines()[0].split(",")
    for column in ("constraint_estimate", "lagrange_multiplier", "cost_limit", "eval/J_C", "eval/violation_rate"):
        assert {f"{column}_square0", f"{column}_square1"} <= set(header), column
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["cost_limit"] == list(ALPHAS) and summary["costs"] == ["square0", "square1"]
    per = summary["final_eval"]["constraints"]
    assert [per[c]["cost_limit"] for c in ("square0", "square1")] == list(ALPHAS)
    assert summary["feasible"] == all(per[c]["feasible"] for c in per)
    assert len(summary["train_final_cost"]) == 2
    assert {"constraint_square0.png", "lambda_square1.png", "eval_square1.png"} <= {
        p.name for p in (run_dir / "plots").iterdir()
    }


def test_a_sweep_of_several_costs_takes_one_alpha_per_cost_for_each_member(tmp_path, capsys):
    """--cost-limits a:b,c:d: each item one member's alphas; results, groups and the Pareto
    plots per constraint; the sweep resumes."""
    from rcpo_jax.host import cli

    run_dir = tmp_path / "sweep"
    flags = [*PAIR_FLAGS[:4], *PAIR_FLAGS[6:], "--run-dir", str(run_dir), "--quiet", "--no-tensorboard"]
    assert cli.main(flags + ["--seeds", "2", "--cost-limits", "0.25:0.09,0.2:0.05", "--num-evals", "1"]) == 0
    results = json.loads((run_dir / "results.json").read_text())
    assert [r["member"] for r in results[:2]] == ["rcpo_alpha0.25_0.09_seed0", "rcpo_alpha0.2_0.05_seed0"]
    assert results[1]["cost_limit"] == [0.2, 0.05] and results[1]["label"] == "RCPO alpha=(0.2, 0.05)"
    for column in ("eval_J_C", "train_J_C", "final_lambda", "eval_feasible"):
        assert results[0][f"{column}_square0"] is not None and f"{column}_square1" in results[0], column
    assert "eval_J_C_mean_square1" in (run_dir / "groups.csv").read_text().splitlines()[0]
    assert {"pareto_square0.png", "pareto_square1.png"} <= {p.name for p in (run_dir / "plots").iterdir()}
    member = json.loads((run_dir / "members" / "rcpo_alpha0.2_0.05_seed0" / "summary.json").read_text())
    assert member["final_eval"]["constraints"]["square1"]["cost_limit"] == 0.05
    assert cli.main(["--resume", str(run_dir), "--num-timesteps", "128", "--quiet", "--no-tensorboard"]) == 0


def test_the_command_refuses_a_limit_count_naming_the_field(tmp_path, capsys):
    from rcpo_jax.host import cli

    for extra, message in (
        (["--cost-limit", "0.25"], "cost_limit: must be 2 values, one per cost"),
        (["--cost-limit", "0.25,x"], "--cost-limit: must be numbers, one per cost (comma-separated), got '0.25,x'"),
        (["--seeds", "2", "--cost-limits", "0.25,0.2"], "cost_limits (--cost-limits): with 2 costs"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            cli.main([*PAIR_FLAGS, "--run-dir", str(tmp_path / "run"), *extra])
        assert exit_info.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_several_costs_take_the_first_costs_preset_and_each_registered_limit():
    from rcpo_jax.host import cli

    args = cli.build_parser().parse_args(["--env", "ant", "--cost", "torque,velocity"])
    cfg, preset, note = cli.resolve_config(args, has_gpu=True)
    assert preset == "ant_torque" and "several costs" in note
    assert cfg.resolved_cost_limit == (0.12, 25.0) and cfg.resolved_constraints == ("mean", "sum")
    assert cfg.num_envs == load_preset("ant_torque")["num_envs"]
