"""rcpo-jax: Reward Constrained Policy Optimization on the accelerator (JAX, Brax, MuJoCo MJX).

The device-side algorithm is in ``rcpo_jax.core``, the constrained environments in
``rcpo_jax.envs``, the host side (the host loop, hooks, logs, checkpoints, sweeps, commands) in
``rcpo_jax.host``; each imports only from the layers before it, and docs/architecture.md draws
the layout. This face is the top: its names load on first use (``_LAZY``), so ``import rcpo_jax``
imports none of JAX, Brax, MJX or the host side.

``rcpo_jax.envs`` is the repository's top-level ``envs/`` folder. pyproject.toml maps it to
``rcpo_jax/envs`` in a wheel and an editable install; in a checkout the package holds a relative
symlink ``rcpo_jax/envs -> ../envs``, so a checkout on ``PYTHONPATH`` (no install) imports it by
the ordinary import system under that one name, and a user's own top-level ``envs`` package
never stands in for it. (A symlink rather than a loader by file path or a ``__path__`` entry
for the repository root, which would make every top-level script an ``rcpo_jax`` submodule;
setuptools' wheel copies the mapped folder and not the link.)
"""

import importlib as _importlib

from rcpo_jax.core import catalogue as _catalogue

_LAZY = {
    "RCPOConfig": "rcpo_jax.core.config",
    "Schedule": "rcpo_jax.core.schedules",
    "check_timescales": "rcpo_jax.core.schedules",
    "Trainer": "rcpo_jax.core.train",
    "TrainState": "rcpo_jax.core.types",
    "Transition": "rcpo_jax.core.types",
    # the core's entry points with the config's env built by name where none is given
    "evaluate_policy": "rcpo_jax.envs.resolve",
    "make_policy": "rcpo_jax.envs.resolve",
    "make_trainer": "rcpo_jax.envs.resolve",
    "train": "rcpo_jax.host.brax_train",
    "load_policy": "rcpo_jax.host.checkpoints",
    "restore_latest": "rcpo_jax.host.checkpoints",
}
_SUBPACKAGES = ("core", "envs", "host")
# The config checks env and cost names against the registry, which is the envs layer's: the core
# imports no env module, so the names reach it from here (core/catalogue.py), loaded on first use.
_catalogue.install(lambda: _importlib.import_module("rcpo_jax.envs.names"))


def __getattr__(name):
    if name in _LAZY:
        value = getattr(_importlib.import_module(_LAZY[name]), name)
        globals()[name] = value  # later lookups skip __getattr__
        return value
    if name in _SUBPACKAGES:
        return _importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__) | set(_SUBPACKAGES))


def make_train(cfg, env=None):
    """Returns the pure ``train(key) -> (TrainState, metrics)`` for ``cfg`` (PureJaxRL style).

    ``env``: the unbatched constrained env, default ``cfg.env`` with ``cfg.cost`` by name.
    ``jax.jit(train)(key)`` runs the whole training as one compiled program;
    ``jax.vmap(train)(keys)`` trains several seeds at once. Metrics are ``[num_iterations]`` arrays.
    On a multi-core CPU, warns (``RuntimeWarning``) when an MJX env's envs per device reach the
    batch at which jaxlib's LAPACK can deadlock (``rcpo_jax.host.cpu``; the CLI says it in its header).
    """
    trainer = __getattr__("make_trainer")(cfg, env)
    # the host's warning, said where the host side is not running the trainer
    _importlib.import_module("rcpo_jax.host.cpu").warn_library_user(trainer, stacklevel=2)
    return trainer.train


__all__ = [
    "RCPOConfig",
    "Schedule",
    "Trainer",
    "TrainState",
    "Transition",
    "check_timescales",
    "evaluate_policy",
    "load_policy",
    "make_policy",
    "make_train",
    "make_trainer",
    "restore_latest",
    "train",
]
__version__ = "1.0.0"
