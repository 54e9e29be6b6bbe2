"""Command lines parsed by tyro, shared by rcpo-train, rcpo-eval, rcpo-plot and rcpo-render: a
command is a frozen dataclass of flags (``Command``), a flag's value is read by a parser whose
error says what was expected (``value``), and every refusal is one line on stderr, ``PROG: error:
...``, exit status 2: a log of a refused run says why in the line it ends with."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import sys
from typing import Any, Callable, Collection, Generic, NoReturn, Optional, Sequence, Set, Type, TypeVar

import tyro
from tyro.constructors import PrimitiveConstructorSpec

T = TypeVar("T")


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
    """A command line refused, in one line (raised from tyro's parse-error hook)."""


def _one_line(event) -> None:
    """tyro's parse-error hook: each refusal a user can make as one line; any other event falls
    through to tyro's own message."""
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
    """A command line: ``parse_args`` reads ``flags`` (a frozen dataclass, each field a flag and
    its docstring the help; a nested dataclass is a group of the help). ``epilog`` (example
    commands) follows the help."""

    flags: Type[T]
    prog: str
    description: str
    epilog: str = ""

    def parse_args(self, argv: Optional[Sequence[str]] = None) -> T:
        """``argv`` (default ``sys.argv[1:]``) parsed; refused in one line, exit status 2."""
        argv = list(sys.argv[1:] if argv is None else argv)
        hook = getattr(getattr(tyro, "_errors", None), "on_parse_error", None)  # private in tyro: may go
        try:
            with hook(_one_line) if hook is not None else contextlib.nullcontext():
                config = (tyro.conf.OmitArgPrefixes,)
                return tyro.cli(self.flags, args=argv, prog=self.prog, description=self.description, config=config)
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


def integer(low: Optional[int] = None, high: Optional[int] = None, allowed: str = "") -> Callable[[str], int]:
    """An integer in ``[low, high]`` (no bound where ``None``), also written as a float with no
    fraction (``1e6``); anything else (``1.5``, ``1e400``, ``abc``) is refused, not truncated.
    ``allowed`` words the range in the error."""
    if not allowed:
        allowed = f"an integer in [{low}, {high}]" if high is not None else "an integer"
        allowed += f" >= {low}" if high is None and low is not None else ""

    def parse(text: str) -> int:
        try:
            number = int(text)
        except ValueError:
            try:
                number = float(text)
            except ValueError:
                number = math.nan
            number = int(number) if math.isfinite(number) and number == int(number) else None
        if number is None or (low is not None and number < low) or (high is not None and number > high):
            raise ValueError(f"must be {allowed}, got {text!r}")
        return number

    return parse


def parse_float(text: str) -> float:
    """A number (``3e-4``, ``inf`` too: the range is the config's to check)."""
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"must be a number, got {text!r}") from None


def finite_at_least_zero(text: str) -> float:
    """A finite number ``>= 0``."""
    if not (math.isfinite(parse_float(text)) and float(text) >= 0):
        raise ValueError(f"must be finite and >= 0, got {text!r}")
    return float(text)


def optional(parse: Callable[[str], Any], what: str) -> Callable[[str], Any]:
    """``none`` / ``null`` / empty -> ``None``, else ``parse(text)``; ``what`` words the error."""

    def parse_optional(text: str):
        if text.strip().lower() in ("none", "null", ""):
            return None
        try:
            return parse(text)
        except ValueError:
            raise ValueError(f"must be {what} or none, got {text!r}") from None

    return parse_optional


def float_list(what: str, parse_list: Callable[[str, str], Sequence[float]]) -> Callable[[str], tuple]:
    """Comma-separated, distinct, finite floats ``>= 0`` (``parse_list(text, what)`` splits)."""

    def parse(text: str) -> tuple:
        values = tuple(parse_list(text, what))
        for number in values:
            if not (math.isfinite(number) and number >= 0):
                raise ValueError(f"every {what} must be finite and >= 0, got {number:g}")
        if len(set(values)) != len(values):
            raise ValueError(f"values must be distinct, got {text!r}")
        return values

    return parse
