"""Config validation: every bad field is refused, naming the field and its allowed range."""

import dataclasses
import re

import pytest

from rcpo_jax import RCPOConfig, Schedule
from rcpo_jax.core.config import FIELD_CHOICES, field_docs
from rcpo_jax.core.presets import list_presets, load_preset


def test_defaults_are_brax_ant_settings_and_valid():
    cfg = RCPOConfig()
    assert (cfg.num_envs, cfg.batch_size, cfg.num_minibatches, cfg.unroll_length) == (4096, 2048, 32, 5)
    assert cfg.unrolls_per_iteration == 16
    assert cfg.env_steps_per_iteration == 4096 * 5 * 16
    assert cfg.sgd_updates_per_iteration == 128
    assert cfg.resolved_cost_limit == 0.12 and cfg.resolved_constraint == "mean"


@pytest.mark.parametrize(
    "field,value",
    [
        ("num_envs", 0),
        ("num_envs", -4),
        ("num_timesteps", 0),
        ("episode_length", 0),
        ("unroll_length", 0),
        ("batch_size", 0),
        ("num_minibatches", 0),
        ("num_epochs", 0),
        ("action_repeat", 0),
        ("num_envs", 2.5),
        ("discount", 1.0),
        ("discount", -0.1),
        ("gae_lambda", 1.5),
        ("clip_epsilon", 0.0),
        ("entropy_cost", -1.0),
        ("reward_scaling", 0.0),
        ("lambda_max", 0.0),
        ("lambda_max", float("inf")),
        ("lambda_init", -1.0),
        ("lambda_init", 1e9),
        ("cost_limit", -0.1),
        ("cost_limit", float("nan")),
        ("theta_max", 0.0),
        ("max_grad_norm", -1.0),
        ("constraint", "max"),
        ("constraint_estimator", "critic"),
        ("env", "pong"),
        ("cost", "noise"),
        ("policy_hidden_sizes", ()),
        ("policy_hidden_sizes", (100_000_000, 100_000_000)),
        ("value_hidden_sizes", (8,) * 65),
        ("actor_lr", 0.0),
        ("lambda_lr", -1.0),
        ("seed", 1.5),
        ("normalize_observations", "yes"),
    ],
)
def test_bad_field_is_refused_with_its_name(field, value):
    with pytest.raises(ValueError, match=rf"^{field}"):
        RCPOConfig().replace(**{field: value})


def test_batch_must_divide_into_env_unrolls():
    with pytest.raises(ValueError, match="batch_size.*multiple of num_envs=3000"):
        RCPOConfig(num_envs=3000)


def test_run_shorter_than_one_iteration_is_refused():
    with pytest.raises(ValueError, match="num_timesteps.*327680"):
        RCPOConfig(num_timesteps=1000)


def test_timescale_violation_is_refused_before_any_compile():
    with pytest.raises(ValueError, match=r"k=0 lambda_lr \(eta1\)=0.05"):
        RCPOConfig(lambda_lr=0.05)
    with pytest.raises(ValueError, match="critic_lr"):
        RCPOConfig(critic_lr=3e-4)


def test_zero_cost_limit_is_valid():
    assert RCPOConfig(cost_limit=0.0).resolved_cost_limit == 0.0


def test_unknown_env_lists_valid_ones():
    with pytest.raises(ValueError, match="env: must be one of .*'ant'.*got 'pong'"):
        RCPOConfig(env="pong")


def test_custom_env_needs_explicit_limit_and_constraint():
    with pytest.raises(ValueError, match="cost_limit"):
        RCPOConfig(env="custom")
    cfg = RCPOConfig(env="custom", cost="mine", cost_limit=1.0, constraint="sum")
    assert cfg.resolved_cost_limit == 1.0 and cfg.resolved_constraint == "sum"


def test_config_is_frozen_and_round_trips_through_dict():
    cfg = RCPOConfig(
        actor_lr=Schedule(3e-4, kind="inverse_power", tau=50.0, power=0.6),
        lambda_lr=Schedule(0.02, kind="inverse_power", tau=50.0, power=0.9),
        env_kwargs={"ctrl_cost_weight": 0.0},
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.num_envs = 1
    assert RCPOConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown config field"):
        RCPOConfig.from_dict({"num_env": 4})


@pytest.mark.parametrize("name", list_presets())
def test_every_shipped_preset_builds(name):
    """Every preset validates, and states each multiplier setting it depends on: a preset whose
    sizes differ from the defaults' sets its own ``lambda_lr`` (the default is eta1 for the
    default sizes, not a fraction of the preset's actor rate)."""
    values = load_preset(name)
    cfg = RCPOConfig.from_dict(values)
    assert cfg.num_iterations >= 1
    assert "lambda_lr" in values, f"{name}: state lambda_lr (eta1) explicitly"


# Fields whose default None means "off" or "the env/cost's registered default" (documented so).
_NONE_MEANS_OFF_OR_REGISTERED = {"cost_limit", "constraint", "theta_max", "max_grad_norm", "target_kl"}


def test_every_field_has_a_docstring_and_a_concrete_default():
    """The docstring under each field is its --help (``field_docs``); every default is a value,
    except the documented "off" / "registered default" Nones, whose docstrings say so."""
    docs = field_docs()
    for field in dataclasses.fields(RCPOConfig):
        doc = docs[field.name]
        assert doc, f"{field.name}: add a one-line docstring under the field"
        assert len(doc) <= 100, f"{field.name}: keep the docstring to one line ({len(doc)} chars)"
        assert field.default is not dataclasses.MISSING, field.name
        if field.name in _NONE_MEANS_OFF_OR_REGISTERED:
            assert field.default is None and "None:" in doc, (field.name, doc)
        else:
            assert field.default is not None, f"{field.name}: give a concrete default"
    for name, allowed in FIELD_CHOICES.items():  # the CLI lists these as the allowed values
        assert getattr(RCPOConfig(), name) in allowed or getattr(RCPOConfig, name) is None, name


def test_the_default_multiplier_rate_is_half_the_actors_per_iteration_rate_at_the_default_sizes():
    """``lambda_lr``'s default 0.0192 is 0.5 x actor_lr 3e-4 x 128 SGD updates per iteration."""
    cfg = RCPOConfig()
    assert cfg.lambda_lr == pytest.approx(0.5 * cfg.actor_lr * cfg.sgd_updates_per_iteration)
    rule = cfg.multiplier_rule
    assert (rule.name, rule.kp, rule.kd, rule.smoothing, rule.scale) == ("pid", 1.0, 1.0, 0.5, 1.0)


@pytest.mark.parametrize(
    "changes,field",
    [
        ({"cost_limit": 1e39}, "cost_limit"),
        ({"lambda_max": 1e39}, "lambda_max"),
        ({"lambda_max": 3.5e38, "lambda_init": 3.4e38}, "lambda_max"),
        ({"lambda_lr": 1e-48, "actor_lr": 1e-47, "critic_lr": 1e-46}, "lambda_lr"),
        ({"entropy_cost": 1e-45}, "entropy_cost"),
        ({"actor_lr": Schedule(3e-4, kind="inverse_power", tau=1e-300, power=1.0)}, r"actor_lr\.tau"),
        ({"critic_lr": Schedule(1e39)}, r"critic_lr\.init"),
        ({"seed": 2**32}, "seed"),  # PRNGKey(2**32) is PRNGKey(0)
    ],
)
def test_values_the_device_cannot_hold_are_refused_naming_the_field(changes, field):
    with pytest.raises(ValueError, match=rf"^{field}: must be .*(float32|2\*\*32).*got"):
        RCPOConfig().replace(**changes)


def test_a_schedule_that_decays_below_float32_within_the_run_is_refused():
    tiny = Schedule(1e-30, kind="inverse_power", tau=1.0, power=4.0)  # 1e-30 / (1 + k)^4
    with pytest.raises(ValueError, match=r"^lambda_lr: .*below float32's smallest normal .* at iteration k=\d+"):
        RCPOConfig(num_timesteps=100 * 327680, lambda_lr=tiny)


# ----- fault suite: bad values for every field, chosen by the field's type -----

_NAN, _INF = float("nan"), float("inf")
_NON_FINITE = [_NAN, _INF, -_INF]
_OUTSIDE_FLOAT32 = [1e39, -1e39, 1e-39, 1e-45, 10**400]  # overflow; subnormal and underflow; beyond float64
_BAD_RATES = (
    _NON_FINITE
    + _OUTSIDE_FLOAT32
    + [
        "3e-4",
        True,
        0.0,
        -1e-3,
        Schedule(_NAN),
        Schedule(3e-4, tau=_INF),
        Schedule("abc"),
        Schedule(3e-4, kind="cosine"),
        Schedule(3e-4, kind="inverse_power", power=_NAN),
        Schedule(1e39),
        Schedule(1e-45),
        Schedule(10**400),
    ]
)
_BAD_BY_TYPE = {
    "float": _NON_FINITE + _OUTSIDE_FLOAT32 + ["0.5", [0.5], True, False, None],
    "Optional[float]": _NON_FINITE + _OUTSIDE_FLOAT32 + ["0.5", [0.5], True, False],
    # one alpha per cost: a 1-sequence is its one number, so [0.5] is no bad value here
    "Optional[CostLimit]": _NON_FINITE
    + _OUTSIDE_FLOAT32
    + ["0.5", True, False]
    + [(0.1, 0.2), (0.1, _NAN), [0.1, -1.0], (0.1, "0.2"), (0.1, True), ()],
    "LearningRate": _BAD_RATES + [None],
    "int": [True, False, 2.5, 4.0, "4", None, _NAN, _INF],
    "bool": [1, 0, "yes", "false", None, 1.0],
    "str": [3, None, "", "no-such-name", ["rollout"]],
    "Optional[str]": [3, "", "no-such-name", ["mean"]],
    "Tuple[int, ...]": [(), (0,), (-8,), (1.5,), (True,), ("8",), 8, "64,64", None],
    "Tuple[Tuple[str, Any], ...]": [[1], 5, "ab", {1: 2}, None],
}


def _bad_values():
    cases = []
    for field in dataclasses.fields(RCPOConfig):
        assert field.type in _BAD_BY_TYPE, f"{field.name}: add bad values for type {field.type!r}"
        cases += [
            pytest.param(field.name, value, id=f"{field.name}={value!r}"[:60]) for value in _BAD_BY_TYPE[field.type]
        ]
    return cases


@pytest.mark.parametrize("field,value", _bad_values())
def test_every_field_refuses_every_bad_value_naming_itself(field, value):
    """NaN, inf, values float32 cannot hold, wrong types and bools where numbers are expected:
    a ``ValueError`` whose message starts with the field's name (``actor_lr.tau`` for a schedule's
    part), raised by the config itself, before anything is built."""
    with pytest.raises(ValueError, match=rf"^{field}\b"):
        RCPOConfig().replace(**{field: value})


def test_evaluations_are_evenly_spaced_the_last_at_the_end_and_bounded():
    steps = RCPOConfig().env_steps_per_iteration

    def iterations(num_iterations, num_evals):
        return RCPOConfig(num_timesteps=num_iterations * steps, num_evals=num_evals).eval_iterations

    assert iterations(100, 10) == tuple(range(10, 101, 10))
    assert iterations(152, 10) == (16, 31, 46, 61, 76, 92, 107, 122, 137, 152)
    assert iterations(4, 10) == (1, 2, 3, 4)  # at most one per iteration
    assert iterations(7, 1) == (7,) and iterations(7, 0) == ()
    for field, value, allowed in (
        ("num_evals", -1, "an integer in [0, 10000]"),
        ("num_evals", 10_001, "an integer in [0, 10000]"),
        ("num_eval_envs", 0, "an integer in [1, 1000000]"),
        ("num_eval_envs", 2.0, "an integer in [1, 1000000]"),
    ):
        with pytest.raises(ValueError, match=rf"^{field}: must be {re.escape(allowed)}, got {value!r}"):
            RCPOConfig(**{field: value})
