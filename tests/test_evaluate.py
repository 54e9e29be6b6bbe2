"""Evaluation on fresh episodes: the bandit (greedy action a: reward a, J_C = a^2) and the risky
chain (multi-step episodes that end early), then the command on a CLI run's checkpoint."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rcpo_jax
from rcpo_jax.core import evaluate as evaluator
from rcpo_jax.envs.resolve import make_learner_evaluator
from rcpo_jax.host import cli, evaluate
import tiny_bandit


def bandit_config(**changes):
    """The tiny bandit of 100 iterations, faster actor and critic rates, raw observations."""
    rates = dict(actor_lr=3e-3, critic_lr=1e-2, normalize_observations=False)
    return tiny_bandit.config(100, **{**rates, **changes})


def constant(a):
    return lambda obs: jnp.full((obs.shape[0], 1), a, jnp.float32)


@pytest.mark.parametrize("a, violated", [(0.3, False), (0.6, True), (-2.0, True)])
def test_bandit_constant_policy_gives_reward_a_and_constraint_a_squared(a, violated):
    cfg = bandit_config()
    result = evaluate.evaluate_policy(cfg, constant(a), 32, jax.random.PRNGKey(0))
    clipped = float(np.clip(a, -1, 1))  # the bandit clips actions to [-1, 1]
    assert result["num_episodes"] == 32 and result["length_mean"] == 1.0
    assert result["reward_mean"] == pytest.approx(clipped) and result["reward_std"] == pytest.approx(0.0)
    assert result["constraint_mean"] == pytest.approx(clipped**2)
    assert result["cost_limit"] == 0.25 and result["constraint"] == "mean"
    # Deterministic and one-step: every episode violates alpha = 0.25 or none does.
    assert result["violation_rate"] == float(violated)
    assert result["feasible"] == (not violated)


def test_stochastic_policy_violation_rate_is_the_fraction_of_violating_episodes():
    cfg = bandit_config()

    def uniform(obs, key):
        return jax.random.uniform(key, (obs.shape[0], 1), minval=-1.0, maxval=1.0)

    result = evaluate.evaluate_policy(cfg, uniform, 4000, jax.random.PRNGKey(1))
    # P(a^2 > 0.25) = P(|a| > 0.5) = 0.5; E[a] = 0; E[a^2] = 1/3.
    assert result["violation_rate"] == pytest.approx(0.5, abs=0.03)
    assert result["reward_mean"] == pytest.approx(0.0, abs=0.03)
    assert result["constraint_mean"] == pytest.approx(1 / 3, abs=0.02)
    episodes = np.array(result["episodes"]["constraint"])
    assert result["violation_rate"] == np.mean(episodes > 0.25)


def chain_config(**changes):
    """``bandit_config``'s sizes and rates on a 5-cell risky chain (normalized observations):
    4-step unrolls, 20-step episodes, 10 iterations."""
    chain = dict(env="risky_chain", cost="crater", unroll_length=4, episode_length=20, num_timesteps=16 * 4 * 10)
    chain.update(normalize_observations=True, env_kwargs={"chain_length": 5, "jump_risk": 0.2, "goal_reward": 10.0})
    return bandit_config(**{**chain, **changes})


def test_multi_step_episodes_stop_at_done_or_at_the_episode_length():
    walk = lambda obs: jnp.zeros((obs.shape[0],), jnp.int32)
    jump = lambda obs: jnp.ones((obs.shape[0],), jnp.int32)
    key = jax.random.PRNGKey(2)
    # Walking: 5 steps of -1 then the goal's +10; never the crater.
    result = evaluate.evaluate_policy(chain_config(), walk, 64, key)
    assert result["length_mean"] == 5.0 and result["reward_mean"] == pytest.approx(5.0)
    assert result["constraint_mean"] == 0.0 and result["violation_rate"] == 0.0
    # Jumping: one step; the crater (J_C = 1 under the "sum" constraint) with probability 0.2.
    result = evaluate.evaluate_policy(chain_config(), jump, 2000, key)
    assert result["length_mean"] == 1.0 and result["constraint"] == "sum"
    craters = np.array(result["episodes"]["constraint"])
    assert set(np.unique(craters)) <= {0.0, 1.0}
    assert result["violation_rate"] == pytest.approx(0.2, abs=0.03)
    assert result["reward_mean"] == pytest.approx(9.0 * (1 - craters.mean()) - craters.mean(), abs=1e-4)
    # A time limit below the walk's length truncates the episodes.
    result = evaluate.evaluate_policy(chain_config(), walk, 8, key, episode_length=3)
    assert result["length_mean"] == 3.0 and result["reward_mean"] == pytest.approx(-3.0)


def test_trained_bandit_policy_evaluates_to_its_greedy_action():
    cfg = bandit_config(num_timesteps=16 * 200)
    state, _ = jax.jit(rcpo_jax.make_train(cfg))(jax.random.PRNGKey(0))
    policy = rcpo_jax.make_policy(cfg, state)
    a = float(policy(jnp.ones((1, 1)))[0, 0])
    result = evaluate.evaluate_policy(cfg, policy, 16, jax.random.PRNGKey(5))
    assert result["reward_mean"] == pytest.approx(a, rel=1e-5)
    assert result["constraint_mean"] == pytest.approx(a * a, rel=1e-5)
    assert result["violation_rate"] == (1.0 if a * a > cfg.resolved_cost_limit else 0.0)
    report = evaluate.format_report(result)
    assert "violation rate" in report and "alpha 0.25" in report


def test_a_learners_mode_and_samples_in_one_vmapped_call_are_the_two_static_evaluations():
    cfg = bandit_config(num_timesteps=16 * 20)
    state, _ = jax.jit(rcpo_jax.make_train(cfg))(jax.random.PRNGKey(0))
    run = make_learner_evaluator(cfg, 64)
    key = jax.random.PRNGKey(3)
    both = jax.jit(jax.vmap(run, in_axes=(None, None, 0)))(state.learner, key, jnp.array([True, False]))
    for index, deterministic in enumerate((True, False)):
        alone = make_learner_evaluator(cfg, 64, deterministic=deterministic)(state.learner, key)
        np.testing.assert_allclose(both["reward"][index], alone["reward"], rtol=1e-6)
    # the mode plays one action everywhere; the samples spread around it
    assert float(np.ptp(both["reward"][0])) < 1e-6 < float(np.std(both["reward"][1]))


def test_the_report_of_several_constraints_has_a_line_each_and_one_verdict():
    result = {
        "num_episodes": 4, "length_mean": 10.0, "reward_mean": 1.5, "reward_std": 0.25,
        "constraint": "mean,sum", "cost_limit": [0.2, 3.0], "constraint_mean": [0.1, 4.0],
        "constraint_std": [0.01, 0.5], "feasible_per_constraint": [True, False],
        "violation_rate": [0.0, 0.75], "feasible": False,
    }  # fmt: skip
    lines = evaluate.format_report(result).splitlines()
    assert lines[:2] == ["episodes: 4 (mean length 10.0 env steps)", "reward: 1.5 +- 0.25"]
    assert lines[2] == "J_C_0 (mean): 0.1 +- 0.01 vs alpha 0.2: satisfied, violation rate 0.0%"
    assert lines[3] == "J_C_1 (sum): 4 +- 0.5 vs alpha 3: VIOLATED, violation rate 75.0%"
    assert lines[4:] == ["all constraints: VIOLATED"]


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match=r"num_episodes: must be an integer in \[1, "):
        evaluator.make_evaluator(bandit_config(), constant(0.1), 0)
    with pytest.raises(SystemExit):
        evaluate.main(["/nonexistent-run", "--episodes", "0"])


def test_command_evaluates_the_latest_checkpoint_of_a_run(tmp_path, capsys):
    run_dir = tmp_path / "run"
    flags = [
        *tiny_bandit.BANDIT,
        *tiny_bandit.QUIET,
        "--num-timesteps",
        "160",
        "--no-normalize-observations",
        "--run-dir",
        str(run_dir),
    ]
    assert cli.main(flags) == 0
    capsys.readouterr()
    assert evaluate.main([str(run_dir), "--episodes", "10", "--cost-limit", "0.0"]) == 0
    out = capsys.readouterr().out
    assert "reward:" in out and "J_C (mean):" in out and "violation rate" in out
    result = json.loads((run_dir / "eval.json").read_text())
    assert result["policy"] == "deterministic" and result["cost_limit"] == 0.0
    assert result["constraint_mean"] == pytest.approx(result["reward_mean"] ** 2, rel=1e-5)
    assert result["violation_rate"] == (1.0 if result["constraint_mean"] > 0 else 0.0)
    assert evaluate.main([str(tmp_path), "--episodes", "4"]) == 1  # a folder without checkpoints
    assert "rcpo-eval: error: no checkpoint in " in capsys.readouterr().err


def test_command_plays_the_policy_the_runs_evaluations_played_unless_a_flag_names_one(tmp_path, capsys):
    """A run with deterministic_eval off is evaluated by sampling (the bandit's J_C, E[a^2],
    then exceeds the squared mean return); --deterministic takes the mode; both flags: exit 2."""
    run_dir = tmp_path / "run"
    flags = [*tiny_bandit.BANDIT, *tiny_bandit.QUIET, "--num-timesteps", "160", "--no-deterministic-eval"]
    assert cli.main([*flags, "--no-normalize-observations", "--run-dir", str(run_dir)]) == 0
    assert json.loads((run_dir / "summary.json").read_text())["final_eval"]["policy"] == "stochastic"
    assert "final eval of 128 sampled episodes: return " in capsys.readouterr().out

    def result(*extra):
        assert evaluate.main([str(run_dir), "--episodes", "64", *extra]) == 0
        return json.loads((run_dir / "eval.json").read_text())

    sampled, mode = result(), result("--deterministic")
    assert sampled["policy"] == "stochastic" and sampled["constraint_mean"] > sampled["reward_mean"] ** 2
    assert mode["policy"] == "deterministic"
    assert mode["constraint_mean"] == pytest.approx(mode["reward_mean"] ** 2, rel=1e-5)
    assert result("--stochastic")["constraint_mean"] == sampled["constraint_mean"]
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:
        evaluate.main([str(run_dir), "--stochastic", "--deterministic"])
    assert stop.value.code == 2 and "--stochastic, --deterministic: give at most one" in capsys.readouterr().err


def test_module_runs_as_a_command_without_the_double_import_warning():
    # `python -m rcpo_jax.host.evaluate` would warn (RuntimeWarning from runpy) if the package
    # imported the command's module; it loads its names lazily, none of them from the host's commands.
    result = subprocess.run(
        [sys.executable, "-W", "error::RuntimeWarning", "-m", "rcpo_jax.host.evaluate", "--help"],
        capture_output=True,
        text=True,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "found in sys.modules" not in result.stderr
    assert rcpo_jax.evaluate_policy is evaluate.evaluate_policy  # envs.resolve's: the env by name, then the core's
