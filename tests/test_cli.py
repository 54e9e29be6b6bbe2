"""The command line: flag parsing, presets, errors before any compile, and a tiny full run."""

import dataclasses
import json

import pytest

from rcpo_jax import RCPOConfig

from rcpo_jax.host import cli
from rcpo_jax.host.checkpoint import resume_config
from rcpo_jax.core.presets import load_preset

BANDIT_FLAGS = [
    "--env", "bandit", "--cost", "square", "--num-envs", "8", "--unroll-length", "1",
    "--batch-size", "8", "--num-minibatches", "2", "--num-epochs", "2", "--episode-length", "1",
    "--num-timesteps", "160", "--lambda-lr", "0.001", "--policy-hidden-sizes", "8",
    "--value-hidden-sizes", "8", "--normalize-observations", "false",
]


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
    args = cli.build_parser().parse_args(["--preset", "ant_torque", "--cost-limit", "0.1",
                                          "--actor-lr", '{"kind": "inverse_power", "init": 3e-4, "tau": 1000, "power": 0.5}'])
    cfg, preset, _ = cli.resolve_config(args)
    assert preset == "ant_torque"
    assert cfg.cost_limit == 0.1 and cfg.num_envs == 4096
    assert cfg.actor_lr.kind == "inverse_power"


def test_bounded_penalty_flag_takes_true_or_false():
    parse = lambda text: cli.build_parser().parse_args(["--bounded-penalty", text]).bounded_penalty  # noqa: E731
    assert (parse("true"), parse("off")) == (True, False)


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
    out = capsys.readouterr().out
    assert "steps/s" in out and "lambda" in out and "done:" in out


ROVER = ["--preset", "mars_rover_crater", "--num-timesteps", "8192", "--quiet"]


@pytest.mark.parametrize("flags,expected", [
    (["--env-kwargs", "[1]"], "--env-kwargs: must be a JSON object"),
    (["--env-kwargs", '{"foo": 1}'], "env_kwargs: env 'mars_rover' refused {"),
    (["--env-kwargs", '{"slip_prob": 2}'], "slip_prob: must be in [0, 1], got 2"),
    (["--num-envs", "1e400"], "--num-envs: must be an integer, got '1e400'"),
    (["--keep-checkpoints", "0"], "--keep-checkpoints: must be a positive integer, got '0'"),
    (["--checkpoint-every", "-1"], "--checkpoint-every: must be an integer >= 0, got '-1'"),
    (["--log-every", "0"], "--log-every: must be a positive integer, got '0'"),
    (["--cost-limit", "1e39"], "cost_limit: must be a finite number that float32 holds"),
    (["--lambda-lr", "1e-48", "--actor-lr", "1e-47", "--critic-lr", "1e-46"],
     "lambda_lr: must be a finite number that float32 holds"),
], ids=["env_kwargs_list", "env_kwargs_unknown", "env_kwargs_out_of_range", "num_envs_overflow",
        "keep_0", "checkpoint_every_negative", "log_every_0", "cost_limit_1e39", "rates_underflow"])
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


@pytest.mark.parametrize("flags,expected", [
    (lambda t: ["--preset", _preset_file(t, '{"env": "bandit",')], "preset {path}: not valid JSON"),
    (lambda t: ["--preset", _preset_file(t, '[1, 2]')],
     "preset {path}: must be a JSON object of config fields, got a list"),
    (["--actor-lr", "inf"], "actor_lr: must be a finite number that float32 holds"),
    (["--actor-lr", '{"init": 3e-4,'], "argument --actor-lr: must be a number or a schedule, not valid JSON"),
    (["--actor-lr", '{"init": 3e-4, "speed": 2}'],
     "argument --actor-lr: unknown schedule key(s) ['speed']; valid: ['init', 'kind', 'tau', 'power']"),
    (["--actor-lr", '{"init": "abc"}'], "actor_lr.init: must be a number, got 'abc'"),
    (["--num-envs", "abc"], "argument --num-envs: must be an integer, got 'abc'"),
    (["--seed", "1.5"], "argument --seed: must be an integer, got '1.5'"),
    (["--seed", "1.5e0"], "argument --seed: must be an integer, got '1.5e0'"),
    (["--discount", "abc"], "argument --discount: must be a number, got 'abc'"),
    (["--cost-limit", "abc"], "argument --cost-limit: must be a number or none, got 'abc'"),
    (["--bounded-penalty", "abc"], "argument --bounded-penalty: must be true or false, got 'abc'"),
    (["--policy-hidden-sizes", "8,x"],
     "argument --policy-hidden-sizes: must be comma-separated positive integers, got '8,x'"),
], ids=["preset_malformed", "preset_list", "rate_inf", "rate_bad_json", "rate_unknown_key",
        "rate_init_abc", "int_abc", "seed_fraction", "seed_fraction_e", "float_abc",
        "optional_float_abc", "bool_abc", "sizes_abc"])
def test_unclear_input_gets_a_clear_message(tmp_path, capsys, flags, expected):
    flags = flags(tmp_path) if callable(flags) else ["--preset", "bandit_known_optimum"] + flags
    with pytest.raises(SystemExit) as exit_info:
        cli.main(flags + ["--run-dir", str(tmp_path / "run"), "--quiet"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert expected.format(path=tmp_path / "preset.json") in err, err
    assert "invalid" not in err and "Traceback" not in err


def test_every_config_flag_refuses_garbage_naming_itself(capsys):
    """No flag answers with a Python-internal parser name ("invalid <lambda> value")."""
    for field in dataclasses.fields(RCPOConfig):
        if field.type in ("str", "Optional[str]"):
            continue  # any text is a string; the config names the field (test_config.py)
        flag = "--" + field.name.replace("_", "-")
        with pytest.raises(SystemExit):
            cli.build_parser().parse_args([flag, "@@"])
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert err.startswith(f"train.py: error: argument {flag}: must be"), err
