"""Values given as text on a command line, shared by `oscid`, `oscid bench` and the baselines' commands.

Env options (`KEY=VALUE`), bounded numbers, and a parser whose every error is
one line with exit code 2 (`Parser`, `run_cli`). No project imports: every
command line, at any layer, can use it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from typing import Any


class CliError(Exception):
    """A bad flag or value: printed as one line, exit code 2."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one `CliError` line, not usage text."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise CliError(message)


def int_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: an integer >= `low` (a bad one is one `argument --x: ...` line)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {value}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


def finite_at_least(low: float) -> Callable[[str], float]:
    """An argparse type: a finite number >= `low`."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a finite number >= {low:g}, got {text!r}") from None
        if not (math.isfinite(value) and value >= low):
            raise argparse.ArgumentTypeError(f"expected a finite number >= {low:g}, got {value!r}")
        return value

    parse.__name__ = f"number >= {low:g}"
    return parse


def run_cli(prog: str, body: Callable[[list[str] | None], int | None], argv: list[str] | None) -> int:
    """Run `body(argv)`; a `CliError` or `ValueError` becomes one `prog: error: ...` line and exit code 2."""
    try:
        return int(body(argv) or 0)
    except (CliError, ValueError) as exc:
        message = " ".join(str(exc).split())
        print(f"{prog}: error: {message}", file=sys.stderr)
        return 2


def env_option(text: str) -> tuple[str, Any]:
    """One `KEY=VALUE` env option (an argparse type); VALUE is JSON when it parses, else the string."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        value = json.loads(raw)
        deep = _depth(value) > MAX_OPTION_DEPTH
    except json.JSONDecodeError:
        value, deep = raw, False
    except RecursionError:  # deeper than the parser's stack
        value, deep = None, True
    if deep:
        shown = raw if len(raw) <= 40 else raw[:40] + "..."
        raise argparse.ArgumentTypeError(
            f"{key.strip()}: the JSON value is nested more than {MAX_OPTION_DEPTH} deep, got {shown!r}"
        )
    return key.strip(), value


#: The deepest nesting of lists and objects an option value may have (the options are numbers and lists of them).
MAX_OPTION_DEPTH = 8


def _depth(value: Any) -> int:
    """How deep lists and dicts nest in `value` (0 for a number or a string), level by level, no recursion."""
    depth, level = 0, [value]
    while depth <= MAX_OPTION_DEPTH:
        containers = [x for x in level if isinstance(x, (list, dict))]
        if not containers:
            break
        depth += 1
        level = [v for x in containers for v in (x.values() if isinstance(x, dict) else x)]
    return depth
