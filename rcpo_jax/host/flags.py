"""Command lines parsed by tyro (rcpo-train, -eval, -plot, -render): a frozen dataclass of flags (``Command``),
values read by parsers whose errors say what was expected (``value``, ``checked``), and every refusal one line
on stderr, ``PROG: error: ...``, exit status 2: a log of a refused run says why in the line it ends with."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import sys
from typing import Any, Callable, Generic, NoReturn, Optional, Sequence, Type, TypeVar

import tyro
from tyro.constructors import PrimitiveConstructorSpec

T = TypeVar("T")


def flag(name: str) -> str:
    """The flag of field ``name``: ``--num-envs`` for ``num_envs``."""
    return "--" + name.replace("_", "-")


class Refused(Exception):
    """Input refused, in one line: ``Command.parse_args`` (and ``launch.train``) print it and exit 2."""


def _one_line(event) -> None:
    """The parse-error hook: each refusal a user can make as one line; other events get tyro's message."""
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


OMIT = (tyro.conf.OmitArgPrefixes,)
HOOK = getattr(getattr(tyro, "_errors", None), "on_parse_error", None)  # private in tyro: may go (then tyro's)


@dataclasses.dataclass(frozen=True)
class Command(Generic[T]):
    """A command line: ``parse_args`` reads ``flags`` (a field's docstring is its help, a nested dataclass a
    group of it); ``epilog`` (example commands) follows the help."""

    flags: Type[T]
    prog: str
    description: str
    epilog: str = ""

    def parse_args(self, argv: Optional[Sequence[str]] = None) -> T:
        """``argv`` (default ``sys.argv[1:]``) parsed; refused in one line, exit status 2."""
        argv = list(sys.argv[1:] if argv is None else argv)
        try:
            with HOOK(_one_line) if HOOK is not None else contextlib.nullcontext():
                return tyro.cli(self.flags, args=argv, prog=self.prog, description=self.description, config=OMIT)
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
    return PrimitiveConstructorSpec(1, metavar, lambda args: parse(args[0]), lambda _: True, lambda v: [str(v)])


def checked(convert: Callable[[str], Any], allowed: str, ok: Callable[[Any], Any] = lambda _: True) -> Callable:
    """A value parser: ``convert(text)`` where that succeeds and ``ok`` holds of it, else
    ``ValueError("must be ALLOWED, got 'TEXT'")``."""

    def parse(text: str) -> Any:
        try:
            result = convert(text)
            if ok(result):
                return result
        except (ValueError, TypeError, OverflowError, AttributeError):
            pass
        raise ValueError(f"must be {allowed}, got {text!r}")

    return parse


def integer(low: Optional[int] = None, high: Optional[int] = None, allowed: str = "") -> Callable[[str], int]:
    """An integer in ``[low, high]`` (no bound where ``None``; ``allowed`` words it), also written as a
    float with no fraction (``1e6``; ``1.5``, ``1e400`` are refused, not truncated)."""
    whole = lambda text: (
        int(text) if text.strip().lstrip("+-").isdigit() else int(float(text)) if float(text).is_integer() else None
    )
    bounds = f" in [{low}, {high}]" if high is not None else f" >= {low}" if low is not None else ""
    ok = lambda n: n is not None and (low is None or n >= low) and (high is None or n <= high)
    return checked(whole, allowed or "an integer" + bounds, ok)


def optional(convert: Callable[[str], Any], what: str) -> Callable[[str], Any]:
    """``none`` / ``null`` / empty -> ``None``, else ``convert(text)``; ``what`` words the error."""
    return checked(
        lambda text: None if text.strip().lower() in ("none", "null", "") else convert(text), f"{what} or none"
    )


parse_float = checked(float, "a number")
"""A number (``3e-4``, ``inf`` too: the range is the config's to check)."""
finite_at_least_zero = checked(float, "finite and >= 0", lambda x: math.isfinite(x) and x >= 0)
"""A finite number ``>= 0``."""


def policy_mode(args, parser: Command) -> Optional[bool]:
    """The policy ``--deterministic`` (its mode: True) or ``--stochastic`` (samples: False) asks for;
    ``None`` for neither (as the run's evaluations). Both given: ``parser``'s usage error."""
    if args.stochastic and args.deterministic:
        parser.error("--stochastic, --deterministic: give at most one (neither: as the run's evaluations)")
    return True if args.deterministic else False if args.stochastic else None
