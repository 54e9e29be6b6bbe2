"""What the host loop (``runner.run_training``) hands to the code that watches a run: the
``RunContext`` and the ``Hook`` base class. Loggers, plots and checkpoints subclass ``Hook``
from here, so none of them imports the runner or the trainer."""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Any, Dict, List, Optional

from rcpo_jax.core.config import RCPOConfig

Row = Dict[str, Any]
"""One iteration's metrics: Python floats (``None`` for non-finite) plus ``iteration``,
``steps_this_run`` and ``wall_time``."""


class NonFiniteError(RuntimeError):
    """Training produced a non-finite value in a guarded part of an update (a loss, parameters,
    an optimizer state, lambda, the normaliser, ...: ``core.guard.GUARDED_NAMES``); the message
    names which."""


@dataclasses.dataclass
class RunContext:
    """What hooks see: the config, the run folder, the trainer, timing so far and each member's
    failure (``"non-finite NAMES at update K"``, ``None`` while its updates are finite; one entry
    for a single run)."""

    cfg: RCPOConfig
    run_dir: pathlib.Path
    trainer: Any
    compile_seconds: float = 0.0
    train_seconds: float = 0.0
    failures: List[Optional[str]] = dataclasses.field(default_factory=list)


class Hook:
    """Base class of run hooks; every method is optional.

    ``rows`` is the chunk's ``[chunk]`` list of ``Row`` s; in a run over a ``[members]`` axis
    (a sweep) it is the ``[members][chunk]`` list of each member's rows, and ``state`` is
    ``None`` in ``on_chunk`` (already donated to the next chunk).

    In a multi-process run only process 0 calls a hook (so logs and files are written once),
    unless its ``all_processes`` is true (checkpoints: every process saves its own shards).
    """

    all_processes = False

    def on_start(self, ctx: RunContext, state) -> None:
        pass

    def on_chunk(self, ctx: RunContext, state, rows: List[Row]) -> None:
        pass

    def on_end(self, ctx: RunContext, state, summary: Dict[str, Any]) -> None:
        pass

    def on_failure(self, ctx: RunContext, error: Exception) -> None:
        pass
