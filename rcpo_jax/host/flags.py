"""Argument parsing shared by the commands (rcpo-train, rcpo-eval, rcpo-plot, rcpo-render): a
parser that takes ``--num_timesteps`` for ``--num-timesteps``, a help layout that keeps example
epilogs as written, and value parsers whose errors say what was expected."""

from __future__ import annotations

import argparse
import math
import sys
import textwrap
from typing import Callable, List, Optional, Sequence


def dashed(token: str) -> str:
    """``--num_timesteps=5`` -> ``--num-timesteps=5``: underscores of a long flag's name become
    dashes (its value, after ``=``, is kept as given); any other token is returned unchanged."""
    if not token.startswith("--") or token == "--":
        return token
    name, sep, value = token.partition("=")
    return name.replace("_", "-") + sep + value


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Wide enough for the flag names, and the description and epilog kept as written (the
    epilog holds example commands, one a line)."""

    def __init__(self, prog: str):
        super().__init__(prog, max_help_position=34, width=100)

    def _split_lines(self, text: str, width: int) -> List[str]:
        # never break inside a flag or a hyphenated word (--num-timesteps, Monte-Carlo)
        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` that accepts every long flag with underscores for its dashes
    (``--num_timesteps``, ``--no_plots``), does not guess abbreviated flags, and lays help out
    with ``HelpFormatter``. Only option names are rewritten (``dashed``), never values, and
    nothing after a bare ``--``."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def parse_known_args(self, args: Optional[Sequence[str]] = None, namespace=None):
        tokens: List[str] = list(sys.argv[1:] if args is None else args)
        end = tokens.index("--") if "--" in tokens else len(tokens)
        tokens = [dashed(t) for t in tokens[:end]] + tokens[end:]
        return super().parse_known_args(tokens, namespace)


def on_off(value: bool) -> str:
    """How help texts show a boolean default: ``on`` / ``off``."""
    return "on" if value else "off"


def parse_int(text: str) -> int:
    """An integer, also written as a float with no fraction (``1e6``); anything else (``1.5``,
    ``1e400``, ``abc``) is refused rather than truncated."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value == int(value)):
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}")
    return int(value)


def int_at_least(minimum: int, allowed: Optional[str] = None) -> Callable[[str], int]:
    """``parse_int`` of a value ``>= minimum``; ``allowed`` words the range in the error."""

    def parse(text: str) -> int:
        try:
            value = parse_int(text)
        except argparse.ArgumentTypeError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"must be {allowed or f'an integer >= {minimum}'}, got {text!r}")
        return value

    return parse


positive_int = int_at_least(1, "a positive integer")


def int_in_range(minimum: int, maximum: int, allowed: str) -> Callable[[str], int]:
    """``parse_int`` of a value in ``[minimum, maximum]``; ``allowed`` words the range in the error."""
    at_least = int_at_least(minimum, allowed)

    def parse(text: str) -> int:
        value = at_least(text)
        if value > maximum:
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}")
        return value

    return parse


def parse_float(text: str) -> float:
    """A number (``3e-4``, ``inf`` too: the range is the config's to check)."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None


def finite_at_least_zero(what: str) -> Callable[[str], float]:
    """A finite number ``>= 0``; ``what`` names it in the error (e.g. ``alpha``)."""

    def parse(text: str) -> float:
        value = parse_float(text)
        if not (math.isfinite(value) and value >= 0):
            raise argparse.ArgumentTypeError(f"must be finite and >= 0 ({what}), got {text!r}")
        return value

    return parse
