"""Non-finite values: a diverged env is reset and counted, a non-finite update stops the CLI
cleanly with its checkpoints intact. The test-only envs build on envs.tiny.ConstrainedBandit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rcpo_jax.envs import registry
from rcpo_jax.envs.tiny import ConstrainedBandit
import rcpo_jax
from rcpo_jax.host import checkpoints, cli
from rcpo_jax.core import sgd as rcpo_sgd
from rcpo_jax.core.guard import GUARDED_NAMES, GUARDED_STATE_FIELDS, nonfinite_flags
from rcpo_jax.core.types import replace_state_field, state_field
import tiny_bandit

STEPS_PER_ITERATION = tiny_bandit.STEPS_PER_ITERATION
FLAGS = [
    *tiny_bandit.SIZES,
    *tiny_bandit.QUIET,
    "--no-normalize-observations",
    "--log-every",
    "1",
    "--checkpoint-every",
    "1",
    "--keep-checkpoints",
    "10",
]


class _CountingBandit(ConstrainedBandit):
    """``envs.tiny.ConstrainedBandit`` (reward a) writing its cost a^2 to ``info["cost"]`` itself,
    with a 1-d ``pipeline_state`` and a per-env step counter ``info["t"]``, which Brax's
    auto-reset carries across episodes."""

    def reset(self, rng):
        return (
            super()
            .reset(rng)
            .replace(
                pipeline_state=jnp.zeros((1,), jnp.float32),
                info={"cost": jnp.zeros((), jnp.float32), "t": jnp.zeros((), jnp.int32), **self.extra_info(rng)},
            )
        )

    def extra_info(self, rng):
        return {}

    def step(self, state, action):
        a = jnp.clip(action[0], -1.0, 1.0)
        state = super().step(state, action)
        return state.replace(info={**state.info, "cost": a * a, "t": state.info["t"] + 1})


class PoisonedBandit(_CountingBandit):
    """About a third of the envs (drawn at reset) return NaN physics and observation at their
    step number ``poison_step``, once."""

    poison_step = 5

    def extra_info(self, rng):
        return {"poisoned": jax.random.uniform(rng) < 0.35}

    def step(self, state, action):
        state = super().step(state, action)
        hit = state.info["poisoned"] & (state.info["t"] == self.poison_step)
        nan_if_hit = jnp.where(hit, jnp.nan, 0.0)
        return state.replace(pipeline_state=state.pipeline_state + nan_if_hit, obs=state.obs + nan_if_hit)


class BlowUpBandit(_CountingBandit):
    """From env step ``blow_up_step`` on, pays a finite but huge reward: the env checks pass, the
    critic's squared error overflows to inf."""

    blow_up_step = 7  # the 4th update (2 steps per env per update)

    def step(self, state, action):
        state = super().step(state, action)
        return state.replace(reward=jnp.where(state.info["t"] >= self.blow_up_step, 1e30, state.reward))


def test_nonfinite_physics_is_reset_counted_and_training_stays_finite():
    env = PoisonedBandit()
    cfg = tiny_bandit.config(6, env="custom", cost_limit=0.25, constraint="mean", normalize_observations=True)
    trainer = rcpo_jax.make_trainer(cfg, env=env)
    init_state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    poisoned = int(np.sum(init_state.envs.env_state.info["poisoned"]))
    assert 0 < poisoned < cfg.num_envs
    state, metrics = jax.jit(trainer.train)(jax.random.PRNGKey(0))
    resets = np.asarray(metrics["nonfinite_env_resets"])
    assert resets.sum() == poisoned  # each poisoned env once, in the 3rd update (steps 5-6)
    assert resets[2] == poisoned and resets.sum() == resets[2]
    np.testing.assert_array_equal(metrics["update_ok"], True)
    for name, values in metrics.items():
        if name != "episode_cost":
            assert np.all(np.isfinite(values)), name
        if name.startswith("nonfinite_") and name != "nonfinite_env_resets":
            assert not np.any(values), name
    for leaf in jax.tree.leaves(
        (
            state.learner.actor_params,
            state.learner.critic_params,
            state.learner.normalizer,
            state.envs.env_state.obs,
            state.envs.env_state.pipeline_state,
        )
    ):
        assert np.all(np.isfinite(leaf))


@pytest.fixture
def blow_up_env(monkeypatch):
    """Registers ``BlowUpBandit`` as env "blow_up" for the CLI of this test only."""
    spec = registry.EnvSpec(
        factory=BlowUpBandit,
        costs={
            "square": registry.CostSpec(
                fn=lambda state, action, next_state: next_state.info["cost"],
                default_limit=0.25,
                constraint="mean",
                description="a^2",
            )
        },
        description="test only",
    )
    monkeypatch.setitem(registry._REGISTRY, "blow_up", spec)
    return "blow_up"


def test_nonfinite_loss_stops_the_cli_cleanly_and_keeps_the_last_checkpoint(blow_up_env, tmp_path, capsys):
    run_dir = tmp_path / "run"
    code = cli.main(
        ["--env", blow_up_env, "--num-timesteps", str(8 * STEPS_PER_ITERATION), "--run-dir", str(run_dir)] + FLAGS
    )
    err = capsys.readouterr().err
    assert code == 3
    assert "non-finite critic_loss" in err and "at update 4" in err, err
    assert f"last good checkpoint: {checkpoints.checkpoint_dir(run_dir) / '3'}" in err
    assert "Traceback" not in err
    # Updates 1-3 are logged and checkpointed; nothing of update 4 was written.
    assert checkpoints.list_checkpoints(run_dir) == [1, 2, 3]
    assert sorted(p.name for p in checkpoints.checkpoint_dir(run_dir).iterdir()) == ["1", "2", "3"]
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 3
    cfg, state = checkpoints.restore_latest(run_dir)
    assert cfg.env == blow_up_env and int(state.iteration) == 3
    assert checkpoints.nonfinite_fields(state) == []
    # Resuming replays update 4 exactly, so it fails the same way and still keeps 1-3.
    assert cli.main(["--resume", str(run_dir), "--quiet", "--log-every", "1", "--no-plots", "--no-tensorboard"]) == 3
    assert "at update 4" in capsys.readouterr().err
    assert checkpoints.list_checkpoints(run_dir) == [1, 2, 3]
    assert len((run_dir / "metrics.jsonl").read_text().splitlines()) == 3


@pytest.mark.slow
def test_mjx_env_with_nonfinite_velocity_is_reset_by_the_training_wrappers():
    """MJX swimmer, 3 envs: env 1's qvel is set to NaN; after one step through the training
    wrappers it is back at its reset state (marked done, nonfinite, reward and cost 0, a finite
    final observation), and envs 0 and 2 stepped exactly as they do without the poisoned env."""
    from rcpo_jax import envs as rcpo_envs
    from rcpo_jax.core.rollout import FINAL_OBS_KEY, NONFINITE_KEY, wrap_for_training

    env = wrap_for_training(rcpo_envs.make("swimmer", cost="torque"), episode_length=1000, action_repeat=1)
    action = jnp.full((3, env.action_size), 0.5)

    @jax.jit
    def reset_and_step(key):
        state = env.reset(jax.random.split(key, 3))
        qvel = state.pipeline_state.qvel.at[1].set(jnp.nan)
        poisoned = state.replace(pipeline_state=state.pipeline_state.replace(qvel=qvel))
        # Both steps in one call of a vmapped function: one compile of the MJX step.
        both = jax.tree.map(lambda a, b: jnp.stack([a, b]), state, poisoned)
        return state, jax.vmap(env.step, in_axes=(0, None))(both, action)

    first, stepped = jax.device_get(reset_and_step(jax.random.PRNGKey(0)))
    clean, hit = (jax.tree.map(lambda x, i=i: x[i], stepped) for i in (0, 1))
    np.testing.assert_array_equal(clean.info[NONFINITE_KEY], 0.0)
    np.testing.assert_array_equal(hit.info[NONFINITE_KEY], [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(hit.done, [0.0, 1.0, 0.0])
    assert hit.reward[1] == 0.0 and hit.info["cost"][1] == 0.0 and hit.info["truncation"][1] == 0.0
    np.testing.assert_array_equal(hit.info[FINAL_OBS_KEY][1], first.obs[1])
    np.testing.assert_array_equal(hit.obs[1], first.obs[1])
    for got, reset_leaf in zip(jax.tree.leaves(hit.pipeline_state), jax.tree.leaves(first.pipeline_state)):
        np.testing.assert_array_equal(got[1], reset_leaf[1])
    for leaf in jax.tree.leaves((hit.obs, hit.reward, hit.info["cost"], hit.info[FINAL_OBS_KEY])):
        assert np.all(np.isfinite(leaf))
    # The other envs stepped as they do beside an unpoisoned env 1.
    np.testing.assert_allclose(hit.obs[[0, 2]], clean.obs[[0, 2]], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(hit.reward[[0, 2]], clean.reward[[0, 2]], rtol=1e-6, atol=1e-6)


def test_a_nonfinite_optimizer_state_stops_the_cli_at_its_first_update(tmp_path, capsys):
    """Huge learning rates overflow the critic's Adam moments at update 1 while the losses and
    parameters stay finite: the run stops there (exit 3), logs nothing of the failing chunk,
    writes no summary and no checkpoint."""
    run_dir = tmp_path / "run"
    code = cli.main(
        [
            "--preset",
            "bandit_square",
            "--actor-lr",
            "1e6",
            "--critic-lr",
            "1e7",
            "--num-timesteps",
            str(20 * 256),
            "--log-every",
            "5",
            "--checkpoint-every",
            "0",
            "--run-dir",
            str(run_dir),
            "--quiet",
            "--no-plots",
            "--no-tensorboard",
        ]
    )
    err = capsys.readouterr().err
    assert code == 3, err
    assert "non-finite critic_opt_state at update 1 " in err, err
    assert "no checkpoint was saved before the failure" in err
    assert (run_dir / "metrics.jsonl").read_text() == ""
    assert not (run_dir / "summary.json").exists()
    assert checkpoints.list_checkpoints(run_dir) == []


# ----- the per-update guard, part by part -----


def _tiny_bandit(**changes):
    return tiny_bandit.config(4, normalize_observations=True).replace(**changes)


def _float_leaves(tree):
    return [x for x in jax.tree.leaves(tree) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact)]


def _poison(tree, value=np.nan):
    """``tree`` with the first element of its first floating-point leaf set to ``value``."""
    leaves, treedef = jax.tree.flatten(tree)
    index = next(i for i, x in enumerate(leaves) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact))
    leaves[index] = jnp.asarray(leaves[index]).ravel().at[0].set(value).reshape(jnp.shape(leaves[index]))
    return jax.tree.unflatten(treedef, leaves)


@pytest.fixture(scope="module")
def bandit_step():
    """``(trainer, jitted train_step, state)`` of a tiny bandit run with the normaliser on, the
    state one update in (kappa known, so every part of the multiplier's state is read)."""
    trainer = rcpo_jax.make_trainer(_tiny_bandit())
    step = jax.jit(trainer.train_step)
    return trainer, step, step(jax.jit(trainer.init)(jax.random.PRNGKey(0)))[0]


def test_every_guarded_name_is_a_metric_and_the_guard_covers_what_a_checkpoint_refuses(bandit_step):
    _, step, state = bandit_step
    _, metrics = step(state)
    assert set(GUARDED_NAMES) <= set(metrics)
    guarded = {f for _, fields in GUARDED_STATE_FIELDS for f in fields}
    assert set(checkpoints._MUST_BE_FINITE) - guarded == {"multiplier.cost_limit"}  # constant, set from the config


@pytest.mark.parametrize("part,fields", GUARDED_STATE_FIELDS, ids=[p for p, _ in GUARDED_STATE_FIELDS])
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf], ids=["nan", "inf", "-inf"])
def test_the_guard_flags_each_part_of_the_state_alone(bandit_step, part, fields, value):
    _, _, state = bandit_step
    losses = {"actor_loss": jnp.zeros(()), "critic_loss": jnp.zeros(())}
    assert not any(bool(f) for f in nonfinite_flags(losses, state).values())
    for field in fields:
        leaves = _float_leaves(state_field(state, field))
        if not leaves:  # e.g. the lambda SGD state: a step count only, nothing can overflow
            assert all(
                jnp.issubdtype(jnp.asarray(x).dtype, jnp.integer) for x in jax.tree.leaves(state_field(state, field))
            ), field
            continue
        flags = nonfinite_flags(losses, replace_state_field(state, field, _poison(state_field(state, field), value)))
        assert [name for name, flag in flags.items() if flag] == [f"nonfinite_{part}"], field


@pytest.mark.parametrize("loss", ["actor_loss", "critic_loss"])
def test_the_guard_flags_each_loss_alone(bandit_step, loss):
    _, _, state = bandit_step
    losses = {"actor_loss": jnp.zeros(()), "critic_loss": jnp.zeros(()), loss: jnp.asarray(np.nan)}
    flags = nonfinite_flags(losses, state)
    assert [name for name, flag in flags.items() if flag] == [f"nonfinite_{loss}"]


def _assert_update_dropped(before, after, metrics, expected):
    """The update's flags include ``expected``, ``update_ok`` is 0 and the state is ``before``."""
    fired = {name for name in GUARDED_NAMES if metrics[name]}
    assert set(expected) <= fired, fired
    assert not metrics["update_ok"]
    for x, y in zip(jax.tree.leaves(before), jax.tree.leaves(after)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize(
    "field,expected",
    [
        ("learner.actor_params", ["nonfinite_actor_params"]),
        ("learner.critic_params", ["nonfinite_critic_params"]),
        ("learner.actor_opt_state", ["nonfinite_actor_opt_state"]),
        ("learner.critic_opt_state", ["nonfinite_critic_opt_state"]),
        ("multiplier.integral", ["nonfinite_lambda"]),
        ("learner.normalizer", ["nonfinite_normalizer"]),
        ("envs.episode_stats", ["nonfinite_episode_stats"]),
    ],
)
def test_a_nonfinite_value_in_the_state_is_caught_by_a_real_update(bandit_step, field, expected):
    """A NaN planted in one part of the state spreads through one real ``train_step``; the
    guard flags that part and the update is dropped (the state returned is the one given)."""
    _, step, state = bandit_step
    poisoned = replace_state_field(state, field, _poison(state_field(state, field)))
    after, metrics = step(poisoned)
    _assert_update_dropped(poisoned, after, jax.device_get(metrics), expected)


def _with_nan_gradient(loss_fn):
    """``loss_fn`` plus ``sqrt(0 * sum(first leaf))``: the same (finite) loss, a NaN gradient."""

    def wrapped(params, *args):
        value, info = loss_fn(params, *args)
        return value + jnp.sqrt(0.0 * jnp.sum(jax.tree.leaves(params)[0])), info

    return wrapped


@pytest.mark.parametrize("network", ["actor", "critic"])
def test_a_nonfinite_gradient_with_a_finite_loss_is_caught(monkeypatch, network):
    """One SGD step per update (so the loss is the one of the step whose gradient is NaN)."""
    # the critics' loss of the default advantage_refresh ("minibatch") is value_loss on their values
    loss_name = {"actor": "actor_loss", "critic": "value_loss"}[network]
    monkeypatch.setattr(rcpo_sgd, loss_name, _with_nan_gradient(getattr(rcpo_sgd, loss_name)))
    trainer = rcpo_jax.make_trainer(_tiny_bandit(num_minibatches=1, num_epochs=1, lambda_lr=1e-4))
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    after, metrics = jax.device_get(jax.jit(trainer.train_step)(state))
    assert not metrics[f"nonfinite_{network}_loss"]  # the loss itself is finite
    _assert_update_dropped(state, after, metrics, [f"nonfinite_{network}_opt_state", f"nonfinite_{network}_params"])


class HugeObservationBandit(_CountingBandit):
    """Observes 1e30 (finite, so the env checks pass): the normaliser's variance overflows."""

    def reset(self, rng):
        return super().reset(rng).replace(obs=jnp.full((1,), 1e30, jnp.float32))

    def step(self, state, action):
        return super().step(state, action).replace(obs=jnp.full((1,), 1e30, jnp.float32))


def test_an_overflowing_normaliser_is_caught():
    cfg = _tiny_bandit(env="custom", cost_limit=0.25, constraint="mean")
    trainer = rcpo_jax.make_trainer(cfg, env=HugeObservationBandit())
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    after, metrics = jax.device_get(jax.jit(trainer.train_step)(state))
    _assert_update_dropped(state, after, metrics, ["nonfinite_normalizer"])
