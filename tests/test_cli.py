"""The command line: flag parsing, presets, errors before any compile, and a tiny full run."""

import dataclasses
import json
import re

import pytest

from rcpo_jax.envs.registry import list_envs
from rcpo_jax import RCPOConfig, Schedule
from rcpo_jax.core.config import FIELD_CHOICES, field_docs
from rcpo_jax.core.presets import list_presets, load_preset
from rcpo_jax.host import cli
from rcpo_jax.host.checkpoints import resume_config
import tiny_bandit

BANDIT_FLAGS = [*tiny_bandit.BANDIT, "--num-timesteps", "160", "--no-normalize-observations"]


def test_unknown_flag_is_an_error(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--env", "ant", "--num-env", "4"])
    assert exit_info.value.code == 2
    assert "unrecognized arguments: --num-env" in capsys.readouterr().err


def test_bad_value_is_refused_naming_the_field(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--preset", "ant_torque", "--discount", "1.5"])
    assert "discount: must be in [0, 1)" in capsys.readouterr().err


def test_flags_override_the_preset():
    args = cli.build_parser().parse_args(
        [
            "--preset",
            "ant_torque",
            "--cost-limit",
            "0.1",
            "--actor-lr",
            '{"kind": "inverse_power", "init": 3e-4, "tau": 1000, "power": 0.5}',
        ]
    )
    cfg, preset, _ = cli.resolve_config(args)
    assert preset == "ant_torque"
    assert cfg.cost_limit == 0.1 and cfg.num_envs == 4096
    assert cfg.actor_lr.kind == "inverse_power"


def test_booleans_are_switches_with_a_no_form():
    """Every bool config field and bool run option is ``--x`` / ``--no-x``; a config field not
    given stays ``None`` (the preset's value stands)."""
    parse = lambda *flags: cli.build_parser().parse_args(list(flags))  # noqa: E731
    bools = [f.name for f in dataclasses.fields(RCPOConfig) if f.type == "bool"]
    assert set(bools) >= {"learn_lambda", "stagger_episodes", "normalize_observations"}
    for name in bools:
        flag = name.replace("_", "-")
        assert getattr(parse(f"--{flag}"), name) is True
        assert getattr(parse(f"--no-{flag}"), name) is False
        assert getattr(parse(), name) is None
    # tensorboard, plots and video are run options: None until resolved (RUN_OPTIONS, or the run's on --resume)
    assert cli.RUN_OPTIONS["tensorboard"] is True and cli.RUN_OPTIONS["plots"] is True
    assert cli.RUN_OPTIONS["video"] is False
    for name, default in (
        ("tensorboard", None),
        ("plots", None),
        ("video", None),
        ("quiet", False),
        ("distributed", False),
    ):
        assert getattr(parse(), name) is default
        assert getattr(parse(f"--{name}"), name) is True and getattr(parse(f"--no-{name}"), name) is False
    cfg, _, _ = cli.resolve_config(
        parse("--preset", "bandit_square", "--no-stagger-episodes", "--no-normalize-advantage")
    )
    assert cfg.stagger_episodes is False and cfg.normalize_advantage is False
    with pytest.raises(SystemExit):
        parse("--stagger-episodes", "true")  # no value: a switch


def _sample_value(field):
    """A value the flag of ``field`` parses: its default as typed on the command line."""
    return cli._shown(field.default) if field.default is not None else "none"


def test_every_flag_also_takes_underscores():
    parser = cli.build_parser()
    for field in dataclasses.fields(RCPOConfig):
        dashed, underscored = "--" + field.name.replace("_", "-"), "--" + field.name
        if field.type == "bool":
            for prefix in ("--", "--no-", "--no_"):
                flags = [prefix + field.name]
                assert getattr(parser.parse_args(flags), field.name) is (prefix == "--"), flags
            continue
        value = _sample_value(field)
        assert parser.parse_args([underscored, value]) == parser.parse_args([dashed, value]), field.name
        assert parser.parse_args([f"{underscored}={value}"]) == parser.parse_args([dashed, value])
    for flags, name, expected in (
        (["--run_dir", "out"], "run_dir", "out"),
        (["--log_every", "3"], "log_every", 3),
        (["--checkpoint_every=0"], "checkpoint_every", 0),
        (["--no_plots"], "plots", False),
        (["--no_tensorboard"], "tensorboard", False),
        (["--cost_limits", "0.1"], "cost_limits", (0.1,)),
        (["--cpu_threads", "1"], "cpu_threads", 1),
    ):
        assert getattr(parser.parse_args(flags), name) == expected, flags
    # values are never rewritten: only the flag's name before "="
    args = parser.parse_args(["--env_kwargs", '{"slip_prob": 0.1}', "--run_dir=a_b"])
    assert args.env_kwargs == (("slip_prob", 0.1),) and args.run_dir == "a_b"


def test_help_shows_every_fields_docstring_default_and_allowed_values(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 0
    text = " ".join(re.sub("[│╭╮╰╯─]", " ", capsys.readouterr().out).split())  # the help's boxes wrap the lines
    docs = field_docs()
    for field in dataclasses.fields(RCPOConfig):
        flag = "--" + field.name.replace("_", "-")
        help_text = cli.field_help(field.name)
        assert docs[field.name] and docs[field.name] in help_text, field.name
        assert f"Default: {cli._shown(field.default)}." in help_text, field.name
        assert flag in text and " ".join(help_text.replace("%%", "%").split()) in text, field.name
    for name, allowed in FIELD_CHOICES.items():
        assert f"One of: {', '.join(allowed)}." in cli.field_help(name)
    env_help = cli.field_help("env")
    assert all(env in env_help for env in list_envs())
    assert "Default: 0.0192." in text and "Default: 32,32,32,32." in text and "Default: none." in text
    # grouped, with the run options in their own groups, and the examples
    for title in (
        "environment and run options",
        "constraint and multiplier options",
        "PPO learner options",
        "networks options",
        "devices and processes",
        "run folder and logging",
        "checkpoints",
        "sweeps",
    ):
        assert title in text, title
    group = text.index("constraint and multiplier options")
    assert group < text.index("--lambda-lr RATE", group) < text.index("PPO learner options")
    assert "examples:" in text and "rcpo-train --resume" in text and "rcpo-eval" in text
    assert "--num_timesteps" in text  # the underscore spelling is explained


def test_every_field_is_in_one_help_group_and_its_parser_follows_the_annotation():
    grouped = [name for _, names in cli.FIELD_GROUPS for name in names]
    assert sorted(grouped) == sorted(f.name for f in dataclasses.fields(RCPOConfig))
    parser = cli.build_parser()
    args = parser.parse_args(
        [
            "--lambda-lr",
            '{"init": 0.01, "kind": "inverse_power", "tau": 10}',
            "--cost-limit",
            "none",
            "--constraint",
            "null",
            "--theta-max",
            "2",
            "--policy-hidden-sizes",
            "8,4",
            "--num-envs",
            "1e3",
        ]
    )
    assert isinstance(args.lambda_lr, Schedule) and args.lambda_lr.tau == 10
    assert (args.cost_limit, args.constraint, args.theta_max) == (None, None, 2.0)
    assert args.policy_hidden_sizes == (8, 4) and args.num_envs == 1000
    with pytest.raises(TypeError, match="new_field: no command-line parser"):
        cli._config_flag("new_field", complex)


def test_env_and_cost_pick_their_preset():
    args = cli.build_parser().parse_args(["--env", "bandit", "--cost", "square", "--seed", "3"])
    cfg, preset, note = cli.resolve_config(args, has_gpu=False)
    assert preset == "bandit_square" and note == ""
    assert cfg == RCPOConfig.from_dict({**load_preset("bandit_square"), "seed": 3})


def test_a_navigation_task_takes_its_own_cost_and_the_family_preset():
    for env, cost, gpu, preset in (
        ("SafetyPointGoal2", None, True, "navigation"),
        ("SafetyCarButton1", None, False, "navigation_cpu"),
        ("SafetyPointPush1", "hazards", True, "navigation"),
        ("SafetyCarButton1", "hazards,gremlins", True, "navigation"),  # several costs: the family's
    ):
        args = cli.build_parser().parse_args(["--env", env] + (["--cost", cost] if cost else []))
        cfg, chosen, _ = cli.resolve_config(args, has_gpu=gpu)
        assert chosen == preset and (cfg.env, cfg.cost) == (env, cost or "cost")
        assert cfg == RCPOConfig.from_dict({**load_preset(preset), "env": env, "cost": cost or "cost"})
    # a cost that the task lacks is still refused by name
    with pytest.raises(ValueError, match="cost: must be one of"):
        cli.resolve_config(
            cli.build_parser().parse_args(["--env", "SafetyPointGoal1", "--cost", "torque"]), has_gpu=True
        )


def test_an_env_and_cost_without_a_preset_are_refused_listing_the_presets(tmp_path, capsys):
    run_dir = tmp_path / "run"
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--env", "risky_chain", "--cost", "crater", "--num-envs", "8", "--run-dir", str(run_dir)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rcpo-train: error: no preset for env 'risky_chain' and cost 'crater'")
    for name in list_presets():
        assert name in err[0]
    assert "--preset NAME" in err[0] and "--defaults" in err[0]
    assert "missing: --num-timesteps, --episode-length" in err[0] and "--num-envs," not in err[0].split("missing:")[1]
    assert not run_dir.exists()


def test_defaults_takes_rcpoconfigs_defaults_and_says_so():
    args = cli.build_parser().parse_args(
        ["--env", "risky_chain", "--cost", "crater", "--defaults", "--lambda-lr", "0.001"]
    )
    cfg, preset, note = cli.resolve_config(args, has_gpu=True)
    assert preset is None
    assert cfg == RCPOConfig(env="risky_chain", cost="crater", lambda_lr=0.001)
    assert cfg.num_envs == RCPOConfig.num_envs and cfg.num_timesteps == RCPOConfig.num_timesteps
    assert "--defaults" in note and "sized for Ant on a GPU" in note and str(RCPOConfig.num_envs) in note
    # it also replaces an existing preset, and does not mix with --preset or --resume
    cfg, preset, _ = cli.resolve_config(
        cli.build_parser().parse_args(["--env", "bandit", "--cost", "square", "--defaults"]), has_gpu=True
    )
    assert preset is None and cfg.num_envs == RCPOConfig.num_envs
    with pytest.raises(ValueError, match="--defaults: not with --preset"):
        cli.resolve_config(cli.build_parser().parse_args(["--preset", "bandit_square", "--defaults"]))


def test_defaults_cannot_be_combined_with_resume(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--resume", str(tmp_path), "--defaults"])
    assert exit_info.value.code == 2
    assert "--defaults cannot be combined with --resume" in capsys.readouterr().err


def test_every_size_given_trains_an_env_and_cost_without_a_preset(tmp_path, capsys):
    sizes = {
        "num_envs": 8,
        "num_timesteps": 32 * 3,
        "episode_length": 4,
        "unroll_length": 2,
        "batch_size": 4,
        "num_minibatches": 4,
        "num_epochs": 1,
    }
    assert set(sizes) == set(cli.SIZE_FIELDS)
    flags = ["--env", "risky_chain", "--cost", "crater"]
    for name, value in sizes.items():
        flags += ["--" + name.replace("_", "-"), str(value)]
    flags += ["--lambda-lr", "0.001", "--policy-hidden-sizes", "8", "--value-hidden-sizes", "8"]
    cfg, preset, note = cli.resolve_config(cli.build_parser().parse_args(flags), has_gpu=True)
    assert preset is None and "no preset for risky_chain/crater" in note
    assert {name: getattr(cfg, name) for name in sizes} == sizes
    run_dir = tmp_path / "run"
    assert (
        cli.main(
            flags + ["--run-dir", str(run_dir), "--quiet", "--no-plots", "--no-tensorboard", "--checkpoint-every", "0"]
        )
        == 0
    )
    assert "no preset for risky_chain/crater" in capsys.readouterr().out
    assert len((run_dir / "metrics.jsonl").read_text().splitlines()) == cfg.num_iterations == 3


def test_console_scripts_name_callable_entry_points(capsys):
    """pyproject.toml's [project.scripts]: each target imports, is callable, and answers
    ``--help`` under its own name (what the installed script runs)."""
    import importlib
    import pathlib

    tomllib = pytest.importorskip("tomllib")

    pyproject = tomllib.loads((pathlib.Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    scripts = pyproject["project"]["scripts"]
    assert set(scripts) == {"rcpo-train", "rcpo-eval", "rcpo-plot", "rcpo-render"}
    for name, target in scripts.items():
        module, _, function = target.partition(":")
        entry = getattr(importlib.import_module(module), function)
        assert callable(entry), target
        with pytest.raises(SystemExit) as exit_info:
            entry(["--help"])
        assert exit_info.value.code == 0, name
        out = capsys.readouterr().out
        assert out.startswith(f"usage: {name} "), (name, out[:80])
        assert "examples:" in out, name


def test_train_py_help_runs_as_a_script():
    import pathlib
    import subprocess
    import sys

    repo = pathlib.Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "train.py", "--help"], cwd=repo, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: train.py ") and "--num-timesteps" in done.stdout


def test_without_gpu_the_cpu_preset_is_announced():
    args = cli.build_parser().parse_args(["--env", "ant", "--cost", "torque"])
    cfg, preset, note = cli.resolve_config(args, has_gpu=False)
    assert preset == "ant_torque_cpu" and "no GPU" in note and cfg.num_envs < 4096
    cfg, preset, note = cli.resolve_config(args, has_gpu=True)
    assert preset == "ant_torque" and note == "" and cfg.num_envs == 4096


def test_chunk_length_divides_the_run():
    from rcpo_jax.host.runner import chunk_length

    assert chunk_length(152, 10) == 8
    assert chunk_length(7, 10) == 7
    assert chunk_length(13, 10) == 1


def test_tiny_run_writes_the_run_folder(tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert cli.main(BANDIT_FLAGS + ["--run-dir", str(run_dir), "--log-every", "5"]) == 0
    config = json.loads((run_dir / "config.json").read_text())
    assert config["env"] == "bandit" and config["num_envs"] == 8
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 10
    assert [r["env_steps"] for r in rows] == [16 * (i + 1) for i in range(10)]
    for key in ("episode_reward", "constraint_estimate", "lagrange_multiplier", "actor_lr"):
        assert rows[-1][key] is not None
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["final"]["env_steps"] == 160
    # 10 evaluations by default, one per iteration here: the last is the run's final_eval
    assert [r["iteration"] for r in rows if "eval/J_C" in r] == list(range(1, 11))
    final = summary["final_eval"]
    assert final["iteration"] == 10 and final["num_episodes"] == 128 and final["J_C"] == rows[-1]["eval/J_C"]
    assert summary["feasible"] == final["feasible"] == (final["J_C"] <= 0.25)
    assert summary["feasible_basis"].startswith("final_eval: mean J_C of 128 deterministic episodes")
    out = capsys.readouterr().out
    assert "steps/s" in out and "lambda" in out
    (done,) = [line for line in out.splitlines() if line.startswith("done:")]
    assert f"final eval of 128 episodes: return {final['return_mean']:.4g} +- " in done
    assert f"J_C {final['J_C']:.4g} vs alpha 0.25 (" in done


def test_a_run_without_evaluations_says_its_figures_are_the_training_episodes(tmp_path, capsys):
    run_dir = tmp_path / "run"
    flags = BANDIT_FLAGS + ["--run-dir", str(run_dir), "--num-evals", "0", "--quiet", "--no-plots"]
    assert cli.main(flags + ["--no-tensorboard"]) == 0
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["final_eval"] is None and summary["feasible"] == summary["train_feasible"]
    (done,) = [line for line in capsys.readouterr().out.splitlines() if line.startswith("done:")]
    assert "final eval" not in done and "; final train reward " in done and ", train J_C " in done


ROVER = ["--preset", "mars_rover_crater", "--num-timesteps", "8192", "--quiet"]


@pytest.mark.parametrize(
    "flags,expected",
    [
        (["--env-kwargs", "[1]"], "--env-kwargs: must be a JSON object"),
        (["--env-kwargs", '{"foo": 1}'], "env_kwargs: env 'mars_rover' refused {"),
        (["--env-kwargs", '{"slip_prob": 2}'], "slip_prob: must be in [0, 1], got 2"),
        (["--num-envs", "1e400"], "--num-envs: must be an integer, got '1e400'"),
        (["--keep-checkpoints", "0"], "--keep-checkpoints: must be a positive integer, got '0'"),
        (["--checkpoint-every", "-1"], "--checkpoint-every: must be an integer >= 0, got '-1'"),
        (["--log-every", "0"], "--log-every: must be a positive integer, got '0'"),
        (["--cost-limit", "1e39"], "cost_limit: must be a finite number that float32 holds"),
        (
            ["--lambda-lr", "1e-48", "--actor-lr", "1e-47", "--critic-lr", "1e-46"],
            "lambda_lr: must be a finite number that float32 holds",
        ),
    ],
    ids=[
        "env_kwargs_list",
        "env_kwargs_unknown",
        "env_kwargs_out_of_range",
        "num_envs_overflow",
        "keep_0",
        "checkpoint_every_negative",
        "log_every_0",
        "cost_limit_1e39",
        "rates_underflow",
    ],
)
def test_bad_run_input_is_one_clear_error_before_anything_is_made(tmp_path, capsys, flags, expected):
    run_dir = tmp_path / "run"
    with pytest.raises(SystemExit) as exit_info:
        cli.main(ROVER + ["--run-dir", str(run_dir)] + flags)
    assert exit_info.value.code == 2
    captured = capsys.readouterr()
    assert expected in captured.err, captured.err
    assert "Traceback" not in captured.err and "compiling" not in captured.out
    assert not run_dir.exists()  # no half-made run folder


@pytest.mark.parametrize("where", ["itself", "parent"])
def test_a_run_dir_that_is_a_file_is_refused(tmp_path, capsys, where):
    existing = tmp_path / "notes.txt"
    existing.write_text("keep me")
    run_dir = existing if where == "itself" else existing / "run"
    with pytest.raises(SystemExit) as exit_info:
        cli.main(ROVER + ["--run-dir", str(run_dir)])
    assert exit_info.value.code == 2
    assert f"--run-dir: {existing} is a file, not a folder" in capsys.readouterr().err
    assert existing.read_text() == "keep me"


def test_env_kwargs_merge_over_the_presets_and_the_help_says_so(capsys):
    preset = dict(RCPOConfig.from_dict(load_preset("mars_rover_crater")).env_kwargs)
    assert set(preset) >= {"layout", "slip_prob", "step_reward", "goal_reward"}
    args = cli.build_parser().parse_args(["--preset", "mars_rover_crater", "--env-kwargs", '{"slip_prob": 0.1}'])
    cfg, _, _ = cli.resolve_config(args)
    assert dict(cfg.env_kwargs) == {**preset, "slip_prob": 0.1}
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    assert "merged over the preset's" in " ".join(capsys.readouterr().out.split())


def test_resume_merges_env_kwargs_over_the_saved_ones():
    saved = RCPOConfig.from_dict(load_preset("mars_rover_crater"))
    same = resume_config(saved, {"env_kwargs": (("slip_prob", 0.2),)}, iteration=1)
    assert same == saved  # a subset equal to the saved values is no change
    with pytest.raises(ValueError, match="cannot change env_kwargs"):
        resume_config(saved, {"env_kwargs": (("slip_prob", 0.1),)}, iteration=1)


def _preset_file(tmp_path, text):
    path = tmp_path / "preset.json"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize(
    "flags,expected",
    [
        (lambda t: ["--preset", _preset_file(t, '{"env": "bandit",')], "preset {path}: not valid JSON"),
        (
            lambda t: ["--preset", _preset_file(t, "[1, 2]")],
            "preset {path}: must be a JSON object of config fields, got a list",
        ),
        (["--actor-lr", "inf"], "actor_lr: must be a finite number that float32 holds"),
        (["--actor-lr", '{"init": 3e-4,'], "argument --actor-lr: must be a number or a schedule, not valid JSON"),
        (
            ["--actor-lr", '{"init": 3e-4, "speed": 2}'],
            "argument --actor-lr: unknown schedule key(s) ['speed']; valid: ['init', 'kind', 'tau', 'power']",
        ),
        (["--actor-lr", '{"init": "abc"}'], "actor_lr.init: must be a number, got 'abc'"),
        (["--num-envs", "abc"], "argument --num-envs: must be an integer, got 'abc'"),
        (["--seed", "1.5"], "argument --seed: must be an integer, got '1.5'"),
        (["--seed", "1.5e0"], "argument --seed: must be an integer, got '1.5e0'"),
        (["--discount", "abc"], "argument --discount: must be a number, got 'abc'"),
        (["--cost-limit", "abc"], "argument --cost-limit: must be a number or none, got 'abc'"),
        (["--stagger-episodes", "abc"], "unrecognized arguments: abc"),
        (
            ["--policy-hidden-sizes", "8,x"],
            "argument --policy-hidden-sizes: must be comma-separated positive integers, got '8,x'",
        ),
    ],
    ids=[
        "preset_malformed",
        "preset_list",
        "rate_inf",
        "rate_bad_json",
        "rate_unknown_key",
        "rate_init_abc",
        "int_abc",
        "seed_fraction",
        "seed_fraction_e",
        "float_abc",
        "optional_float_abc",
        "bool_abc",
        "sizes_abc",
    ],
)
def test_unclear_input_gets_a_clear_message(tmp_path, capsys, flags, expected):
    flags = flags(tmp_path) if callable(flags) else ["--preset", "bandit_square"] + flags
    with pytest.raises(SystemExit) as exit_info:
        cli.main(flags + ["--run-dir", str(tmp_path / "run"), "--quiet"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert expected.format(path=tmp_path / "preset.json") in err, err
    assert "invalid" not in err and "Traceback" not in err


def test_every_config_flag_refuses_garbage_naming_itself(capsys):
    """No flag answers with a Python-internal parser name ("invalid <lambda> value")."""
    for field in dataclasses.fields(RCPOConfig):
        if field.type in ("str", "Optional[str]", "bool"):
            continue  # any text is a string (the config names the field: test_config.py); bools take no value
        flag = "--" + field.name.replace("_", "-")
        with pytest.raises(SystemExit):
            cli.build_parser().parse_args([flag, "@@"])
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert err.startswith(f"rcpo-train: error: argument {flag}: must be"), err
