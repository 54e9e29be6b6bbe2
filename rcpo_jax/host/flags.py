"""Command lines parsed by tyro, shared by rcpo-train, rcpo-eval, rcpo-plot and rcpo-render: a
command is a frozen dataclass of flags (``Command``), a flag's value is read by a parser whose
error says what was expected (``value``), and every refusal is one line on stderr, ``PROG: error:
...``, exit status 2: a log of a refused run says why in the line it ends with."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import sys
from typing import Any, Callable, Collection, Generic, List, NoReturn, Optional, Sequence, Set, Type, TypeVar

import tyro
from tyro.constructors import PrimitiveConstructorSpec

T = TypeVar("T")


def flag(name: str) -> str:
    """The flag of field ``name``: ``--num-envs`` for ``num_envs``."""
    return "--" + name.replace("_", "-")


def given(argv: Sequence[str], names: Collection[str]) -> Set[str]:
    """The fields of ``names`` that ``argv`` gives as flags (``--num_envs=8``, ``--no-plots``
    too): the others keep the preset's value, or on ``--resume`` the run's."""
    found = set()
    for token in argv:
        if token == "--":
            break
        if token.startswith("--"):
            name = token[2:].partition("=")[0].replace("-", "_")
            found.add(name[3:] if name.startswith("no_") and name[3:] in names else name)
    return found & set(names)


class Refused(Exception):
    """A command line refused, in one line (raised from tyro's parse-error hook)."""


def _one_line(event) -> None:
    """tyro's parse-error hook: the refusals a user can make, as one line each; any other
    event falls through to tyro's own message."""
    errors = tyro._errors
    argument = getattr(event, "argument", None)
    where = f"argument {argument.lowered.name_or_flags[0]}: " if argument is not None else ""
    if isinstance(event, errors.UnrecognizedArgs):
        raise Refused("unrecognized arguments: " + " ".join(event.tokens))
    if isinstance(event, errors.InstantiationFailure):
        raise Refused(where + event.message)
    if isinstance(event, errors.InvalidChoice):
        raise Refused(f"{where}must be one of {', '.join(event.choices)}, got {event.value!r}")
    if isinstance(event, errors.BadValue):
        raise Refused(f"{where}expected a value" if event.offending_value is None else f"{where}takes no value")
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
        hook = getattr(getattr(tyro, "_errors", None), "on_parse_error", None)  # tyro's hook is private
        try:
            with hook(_one_line) if hook is not None else contextlib.nullcontext():
                return tyro.cli(
                    self.flags,
                    args=argv,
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
        self.exit(2, f"{self.prog}: error: {message}\n")

    def exit(self, status: int = 0, message: Optional[str] = None) -> NoReturn:
        if message:
            sys.stderr.write(message)
        sys.exit(status)


def value(parse: Callable[[str], Any], metavar: str) -> PrimitiveConstructorSpec:
    """A flag of one value, read by ``parse`` (for ``Annotated[type, value(...)]``): the
    ``ValueError`` it raises is the refusal's text."""
    return PrimitiveConstructorSpec(
        nargs=1,
        metavar=metavar,
        instance_from_str=lambda args: parse(args[0]),
        is_instance=lambda _: True,
        str_from_instance=lambda v: [str(v)],
    )


def parse_int(text: str) -> int:
    """An integer, also written as a float with no fraction (``1e6``); anything else (``1.5``,
    ``1e400``, ``abc``) is refused rather than truncated."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        number = float(text)
    except ValueError:
        number = math.nan
    if not (math.isfinite(number) and number == int(number)):
        raise ValueError(f"must be an integer, got {text!r}")
    return int(number)


def integer(low: int, high: Optional[int] = None, allowed: Optional[str] = None) -> Callable[[str], int]:
    """``parse_int`` of a value in ``[low, high]``; ``allowed`` words the range in the error."""
    allowed = allowed or (f"an integer in [{low}, {high}]" if high is not None else f"an integer >= {low}")

    def parse(text: str) -> int:
        try:
            number = parse_int(text)
        except ValueError:
            number = None
        if number is None or number < low or (high is not None and number > high):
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
    number = parse_float(text)
    if not (math.isfinite(number) and number >= 0):
        raise ValueError(f"must be finite and >= 0, got {text!r}")
    return number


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


def float_list(what: str, parse_list: Callable[[str, str], List[float]]) -> Callable[[str], tuple]:
    """Comma-separated, distinct, finite floats ``>= 0`` (``parse_list(text, what)`` splits)."""

    def parse(text: str) -> tuple:
        values = parse_list(text, what)
        for number in values:
            if not (math.isfinite(number) and number >= 0):
                raise ValueError(f"every {what} must be finite and >= 0, got {number:g}")
        if len(set(values)) != len(values):
            raise ValueError(f"values must be distinct, got {text!r}")
        return tuple(values)

    return parse
