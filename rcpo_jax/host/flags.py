"""Command lines parsed by tyro, shared by rcpo-train, rcpo-eval, rcpo-plot and rcpo-render: a
command is a frozen dataclass of flags (``Command``; a field's docstring is its help, a nested
dataclass a group of it), a flag's value is read by a parser whose error says what was expected
(``value``, ``checked``), and every refusal is one line on stderr, ``PROG: error: ...``, exit
status 2: a log of a refused run says why in the line it ends with."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import sys
from typing import Any, Callable, Collection, Generic, NoReturn, Optional, Sequence, Set, Type, TypeVar

import tyro
from tyro.constructors import PrimitiveConstructorSpec

T = TypeVar("T")
NONE = ("none", "null", "")
"""What clears an optional value (``optional``)."""


def flag(name: str) -> str:
    """The flag of field ``name``: ``--num-envs`` for ``num_envs``."""
    return "--" + name.replace("_", "-")


def given(argv: Sequence[str], names: Collection[str]) -> Set[str]:
    """The fields of ``names`` that ``argv`` gives as flags (``--num_envs=8``, ``--no-plots`` too)."""
    found = set()
    for token in argv[: list(argv).index("--")] if "--" in argv else argv:
        name = token[2:].partition("=")[0].replace("-", "_") if token.startswith("--") else ""
        found.add(name[3:] if name.startswith("no_") and name[3:] in names else name)
    return found & set(names)


class Refused(Exception):
    """Input refused, in one line: ``Command.parse_args`` (and ``launch.train``) print it and exit 2."""


def _one_line(event) -> None:
    """tyro's parse-error hook (``tyro._errors``: private, so ``Command`` goes on without it where it
    is gone): each refusal a user can make as one line; other events get tyro's own message."""
    errors, argument = tyro._errors, getattr(event, "argument", None)
    where = f"argument {argument.lowered.name_or_flags[0]}: " if argument is not None else ""
    if isinstance(event, errors.UnrecognizedArgs):
        raise Refused("unrecognized arguments: " + " ".join(event.tokens))
    if isinstance(event, errors.InstantiationFailure):
        raise Refused(where + event.message)
    if isinstance(event, errors.InvalidChoice):
        raise Refused(f"{where}must be one of {', '.join(event.choices)}, got {event.value!r}")
    if isinstance(event, errors.BadValue):
        raise Refused(where + ("expected a value" if event.offending_value is None else "takes no value"))
    if isinstance(event, errors.MissingArgs):
        names = [a.arg.lowered.metavar or a.arg.lowered.name_or_flags[0] for a in event.missing_arguments]
        raise Refused("the following arguments are required: " + ", ".join(names))


@dataclasses.dataclass(frozen=True)
class Command(Generic[T]):
    """A command line: ``parse_args`` reads ``flags`` (a frozen dataclass); ``epilog`` (example
    commands) follows the help."""

    flags: Type[T]
    prog: str
    description: str
    epilog: str = ""

    def parse_args(self, argv: Optional[Sequence[str]] = None) -> T:
        """``argv`` (default ``sys.argv[1:]``) parsed; refused in one line, exit status 2."""
        hook = getattr(getattr(tyro, "_errors", None), "on_parse_error", None)
        try:
            with hook(_one_line) if hook is not None else contextlib.nullcontext():
                return tyro.cli(
                    self.flags,
                    args=list(sys.argv[1:] if argv is None else argv),
                    prog=self.prog,
                    description=self.description,
                    config=(tyro.conf.OmitArgPrefixes,),
                )
        except Refused as refused:
            self.error(str(refused))
        except SystemExit as stop:
            if stop.code == 0 and self.epilog:  # after --help
                print(self.epilog)
            raise

    def error(self, message: str) -> NoReturn:
        """``PROG: error: MESSAGE`` on stderr, exit status 2."""
        print(f"{self.prog}: error: {message}", file=sys.stderr, flush=True)
        sys.exit(2)


def value(parse: Callable[[str], Any], metavar: str) -> PrimitiveConstructorSpec:
    """A flag of one value read by ``parse`` (``Annotated[type, value(...)]``); the
    ``ValueError`` it raises is the refusal's text."""
    return PrimitiveConstructorSpec(
        nargs=1,
        metavar=metavar,
        instance_from_str=lambda args: parse(args[0]),
        is_instance=lambda _: True,
        str_from_instance=lambda v: [str(v)],
    )


def checked(convert: Callable[[str], Any], allowed: str, ok: Callable[[Any], Any] = lambda _: True) -> Callable:
    """A value parser: ``convert(text)`` where that succeeds and ``ok`` holds of it, else
    ``ValueError("must be ALLOWED, got 'TEXT'")``."""

    def parse(text: str) -> Any:
        try:
            result = convert(text)
            if ok(result):
                return result
        except (ValueError, TypeError, OverflowError):
            pass
        raise ValueError(f"must be {allowed}, got {text!r}")

    return parse


def _whole(text: str) -> int:
    """An integer, also written as a float with no fraction (``1e6``; not ``1.5``, ``1e400``)."""
    try:
        return int(text)
    except ValueError:
        if not float(text).is_integer():
            raise
        return int(float(text))


def integer(low: Optional[int] = None, high: Optional[int] = None, allowed: str = "") -> Callable[[str], int]:
    """An integer in ``[low, high]`` (no bound where ``None``); ``allowed`` words the range."""
    bounds = f" in [{low}, {high}]" if high is not None else f" >= {low}" if low is not None else ""
    return checked(
        _whole, allowed or "an integer" + bounds, lambda n: (low is None or n >= low) and (high is None or n <= high)
    )


def optional(convert: Callable[[str], Any], what: str) -> Callable[[str], Any]:
    """``none`` / ``null`` / empty -> ``None``, else ``convert(text)``; ``what`` words the error."""
    return checked(lambda text: None if text.strip().lower() in NONE else convert(text), f"{what} or none")


parse_float = checked(float, "a number")
"""A number (``3e-4``, ``inf`` too: the range is the config's to check)."""
finite_at_least_zero = checked(float, "finite and >= 0", lambda x: math.isfinite(x) and x >= 0)
"""A finite number ``>= 0``."""
