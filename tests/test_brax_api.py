"""``rcpo_jax.train``: a script written against Brax's ``ppo.train`` runs with only the import
changed; every Brax keyword is mapped, handled or refused by name; refusals come before any
compile."""

import functools
import inspect
import math

import jax
import jax.numpy as jnp
import pytest
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.ppo import train as brax_ppo

import rcpo_jax
from rcpo_jax import envs
from rcpo_jax.core.config import RCPOConfig
from rcpo_jax.envs.tiny import ConstrainedBandit
from rcpo_jax.host.brax_train import BRAX_KEYWORDS, CRITIC_TO_ACTOR_LR, _same, config_of

BRAX_IMPORTS = "from brax.training.agents.ppo import train as ppo\n"
RCPO_IMPORTS = "import rcpo_jax as ppo\n"
SCRIPT = """
import functools
import jax
from brax.training.agents.ppo import networks as ppo_networks

x_data, y_data, y_dataerr = [], [], []


def progress(num_steps, metrics):
    x_data.append(num_steps)
    y_data.append(metrics["eval/episode_reward"])
    y_dataerr.append(metrics["eval/episode_reward_std"])


train_fn = functools.partial(
    ppo.train,
    num_timesteps=96,
    num_evals=3,
    reward_scaling=1.0,
    episode_length=1,
    normalize_observations=True,
    action_repeat=1,
    unroll_length=1,
    num_minibatches=2,
    num_updates_per_batch=2,
    discounting=0.97,
    learning_rate=3e-4,
    entropy_cost=1e-2,
    num_envs=8,
    batch_size=8,
    num_eval_envs=16,
    seed=0,
    network_factory=functools.partial(
        ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=(8,), value_hidden_layer_sizes=(8,)
    ),
    cost_limit=0.25,
)
make_inference_fn, params, _ = train_fn(environment=env, progress_fn=progress)

inference_fn = make_inference_fn(params)
jit_inference_fn = jax.jit(inference_fn)
jit_reset, jit_step = jax.jit(env.reset), jax.jit(env.step)
state = jit_reset(jax.random.PRNGKey(0))
act, _ = jit_inference_fn(state.obs, jax.random.PRNGKey(1))
state = jit_step(state, act)
"""
"""A Brax-docs training script on ``env`` (Playground's ``registry.load``); ``cost_limit`` is the
one keyword Brax lacks."""


def test_a_brax_style_script_runs_with_only_the_import_changed():
    namespace = {"env": envs.make("bandit", cost="square")}
    exec(RCPO_IMPORTS + SCRIPT, namespace)
    assert namespace["x_data"] == [0, 48, 96]  # num_evals=3: step 0, then two more over the run
    assert all(math.isfinite(y) for y in namespace["y_data"] + namespace["y_dataerr"])
    assert namespace["act"].shape == (1,) and bool(jnp.all(jnp.abs(namespace["act"]) <= 1))
    assert math.isfinite(float(namespace["state"].reward))
    # With Brax's import, its train_fn binds to Brax's own ppo.train (less cost_limit): the script is Brax's.
    brax_namespace = {}
    exec(BRAX_IMPORTS + SCRIPT[: SCRIPT.index("make_inference_fn, params")], brax_namespace)
    train_fn = brax_namespace["train_fn"]
    assert train_fn.func is brax_ppo.train
    keywords = {k: v for k, v in train_fn.keywords.items() if k != "cost_limit"}
    inspect.signature(brax_ppo.train).bind(environment=None, progress_fn=None, **keywords)


PLAYGROUND_SCRIPT = """
import functools
import jax
from brax.training.agents.ppo import networks as ppo_networks
from mujoco_playground import registry, wrapper

env = registry.load("CartpoleBalance", config_overrides={"episode_length": 8})
steps = []
train_fn = functools.partial(
    ppo.train,
    num_timesteps=64,
    num_evals=2,
    episode_length=8,
    action_repeat=1,
    unroll_length=4,
    num_minibatches=2,
    num_updates_per_batch=1,
    num_envs=4,
    batch_size=4,
    num_eval_envs=4,
    network_factory=functools.partial(
        ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=(8,), value_hidden_layer_sizes=(8,)
    ),
    cost_limit=0.25,
    cost="torque",
)
make_inference_fn, params, metrics = train_fn(
    environment=env, wrap_env_fn=wrapper.wrap_for_brax_training, progress_fn=lambda n, m: steps.append((n, m))
)
state = jax.jit(env.reset)(jax.random.PRNGKey(0))
act, _ = jax.jit(make_inference_fn(params, deterministic=True))(state.obs, jax.random.PRNGKey(1))
state = jax.jit(env.step)(state, act)
"""
"""MuJoCo Playground's training recipe (``registry.load``, ``wrap_for_brax_training``) on
rcpo_jax.train; ``cost_limit`` and ``cost`` are the keywords Brax lacks."""


def test_a_playground_style_script_runs_with_only_the_import_changed():
    namespace = {}
    exec(RCPO_IMPORTS + PLAYGROUND_SCRIPT, namespace)
    steps = namespace["steps"]
    assert [n for n, _ in steps] == [0, 64]
    assert all(math.isfinite(m["eval/J_C"]) and m["cost_limit"] == 0.25 for _, m in steps)
    assert namespace["act"].shape == (1,) and math.isfinite(float(namespace["state"].reward))
    with pytest.raises(TypeError, match="wrap_env_fn=.*only None or Playground's"):
        rcpo_jax.train(namespace["env"], 64, wrap_env_fn=lambda env, **kw: env, cost="torque", cost_limit=0.25)
    with pytest.raises(TypeError, match="writes no info\\['cost'\\]; pass cost='torque'"):
        rcpo_jax.train(namespace["env"], 64, cost_limit=0.25, episode_length=8)


def test_inference_fn_returns_actions_and_extras_as_brax_and_progress_has_the_constraint():
    seen = []
    make_inference_fn, params, metrics = rcpo_jax.train(
        ConstrainedBandit(),
        num_timesteps=64,
        cost_fn=lambda state, action, next_state: jnp.square(action[0]),
        cost_limit=0.25,
        num_envs=8,
        batch_size=8,
        num_minibatches=2,
        num_updates_per_batch=2,
        unroll_length=1,
        episode_length=1,
        policy_hidden_sizes=(8,),
        value_hidden_sizes=(8,),
        num_eval_envs=8,
        progress_fn=lambda steps, m: seen.append((steps, m)),
    )
    assert [steps for steps, _ in seen] == [64]  # num_evals=1 (Brax's default): one call, at the end
    assert {"eval/episode_reward", "eval/J_C", "eval/violation_rate", "J_C", "lambda", "training/sps"} <= set(metrics)
    assert {"eval/epoch_eval_time", "eval/sps", "eval/avg_episode_length"} <= set(metrics)
    assert not [name for name in metrics if name.startswith("training/eval")]  # no evaluation twice
    assert metrics["J_C"] == seen[-1][1]["training/constraint_estimate"] and metrics["cost_limit"] == 0.25
    assert len(params) == 3  # (normalizer, policy, value), Brax's layout
    obs, key = jnp.ones((5, 1)), jax.random.PRNGKey(0)
    action, extras = make_inference_fn(params)(obs, key)
    assert action.shape == (5, 1) and set(extras) == {"log_prob", "raw_action"}
    mode, none = make_inference_fn(params, deterministic=True)(obs, key)
    assert none == {} and mode.shape == (5, 1)
    cfg, env, _ = config_of(ConstrainedBandit(), 64, _sizes(cost="torque"))
    policy = rcpo_jax.make_policy(cfg, params_learner(params), env=env)
    assert jnp.allclose(policy(obs), mode)


def params_learner(params):
    """A stand-in ``LearnerState`` of Brax-layout params for ``make_policy``."""

    class Learner:
        normalizer, actor_params, critic_params = params

    return Learner()


def _sizes(**extra):
    sizes = dict(num_envs=8, batch_size=8, num_minibatches=2, num_updates_per_batch=2, unroll_length=1)
    sizes.update(episode_length=1, policy_hidden_sizes=(8,), value_hidden_sizes=(8,), cost_limit=0.25)
    return {**sizes, **extra}


def test_every_brax_keyword_is_in_the_table():
    """Fails when a Brax release adds a ppo.train keyword the table does not name."""
    signature = inspect.signature(brax_ppo.train).parameters
    assert set(BRAX_KEYWORDS) == set(signature)
    fields = {f for f in RCPOConfig.__dataclass_fields__}
    for name, rule in BRAX_KEYWORDS.items():
        assert (rule.field is not None) + bool(rule.handled) + bool(rule.accepted) == 1, name
        if rule.field is not None:
            assert rule.field in fields, name
        # Brax's default is accepted (a script that spells it out still runs), except where
        # rcpo-jax does otherwise: it always bootstraps at the time limit, Brax by default not.
        if rule.accepted and name != "bootstrap_on_timeout":
            assert any(_same(signature[name].default, a) for a in rule.accepted), name


@pytest.mark.parametrize(
    "keyword, value, named",
    [
        ("not_a_keyword", 1, "not_a_keyword"),
        ("randomization_fn", lambda sys, rng: (sys, sys), "randomization_fn"),
        ("wrap_env", False, "wrap_env"),
        ("vision", True, "vision"),
        ("num_resets_per_eval", 2, "num_resets_per_eval"),
        ("save_checkpoint_path", "/tmp/x", "save_checkpoint_path"),
        ("network_factory", functools.partial(ppo_networks.make_ppo_networks, activation=jax.nn.relu), "activation"),
        ("network_factory", lambda *a, **k: None, "network_factory"),
        ("discount", 0.9, "discount"),  # besides discounting: given twice
    ],
)
def test_unknown_and_unmappable_keywords_are_refused_by_name(keyword, value, named):
    kwargs = _sizes(discounting=0.97, **{keyword: value})
    with pytest.raises(TypeError, match=named):
        rcpo_jax.train(ConstrainedBandit(), 64, cost="torque", **kwargs)


def test_mapped_values_land_in_the_config():
    factory = functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=(16, 16))
    kwargs = _sizes(learning_rate=6e-4, discounting=0.9, clipping_epsilon=0.2, num_updates_per_batch=3)
    kwargs.update(network_factory=factory, learning_rate_schedule="ADAPTIVE_KL", desired_kl=0.02, cost="square")
    del kwargs["policy_hidden_sizes"], kwargs["value_hidden_sizes"]  # network_factory sets them
    cfg, env, options = config_of("bandit", 96, kwargs)
    assert env is None and cfg.env == "bandit" and cfg.cost == "square"
    assert (cfg.discount, cfg.clip_epsilon, cfg.num_epochs, cfg.target_kl) == (0.9, 0.2, 3, 0.02)
    assert cfg.actor_lr == 6e-4 and cfg.critic_lr == pytest.approx(CRITIC_TO_ACTOR_LR * 6e-4)
    assert cfg.policy_hidden_sizes == (16, 16) and cfg.value_hidden_sizes == (256,) * 5
    # lambda stays the slowest timescale: half the actor's per-iteration rate (3 x 2 updates)
    assert cfg.lambda_lr == pytest.approx(0.5 * 6e-4 * 6)
    cfg, env, _ = config_of(ConstrainedBandit(), 96, _sizes(cost="torque"))
    assert cfg.env == "custom" and cfg.resolved_constraint == "mean" and env is not None
    # Brax's num_evals counts the evaluation at step 0; RCPOConfig's those after iterations
    assert (cfg.num_evals, cfg.num_eval_envs) == (1, 128)
    cfg, _, _ = config_of("bandit", 96, _sizes(cost="square", num_evals=3, num_eval_envs=16))
    assert (cfg.num_evals, cfg.num_eval_envs, cfg.eval_iterations) == (2, 16, (3, 6))
    assert config_of("bandit", 96, _sizes(cost="square", num_evals=3, run_evals=False))[0].num_evals == 0
    # Brax's evaluations sample unless deterministic_eval=True, and so do ours through this API
    assert config_of("bandit", 96, _sizes(cost="square"))[0].deterministic_eval is False
    assert config_of("bandit", 96, _sizes(cost="square", deterministic_eval=True))[0].deterministic_eval is True
    with pytest.raises(ValueError, match=r"num_eval_envs: must be an integer in \[1, 1000000\], got 0"):
        config_of("bandit", 96, _sizes(cost="square", num_eval_envs=0))


def test_a_brax_env_without_a_cost_needs_one():
    with pytest.raises(TypeError, match="cost_fn"):
        rcpo_jax.train(ConstrainedBandit(), 64, **_sizes())
    with pytest.raises(ValueError, match="cost_limit"):
        rcpo_jax.train(ConstrainedBandit(), 64, cost="torque", **{**_sizes(), "cost_limit": None})
