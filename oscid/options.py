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
from pathlib import Path
from typing import Any, TypeVar

N = TypeVar("N", int, float)


class CliError(Exception):
    """A bad flag or value: printed as one line, exit code 2."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one `CliError` line, not usage text."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise CliError(message)


def int_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: an integer >= `low` (a bad one is one `argument --x: ...` line)."""
    return _at_least(int, low, f"an integer >= {low}", f"integer >= {low}")


def finite_at_least(low: float) -> Callable[[str], float]:
    """An argparse type: a finite number >= `low`."""
    return _at_least(float, low, f"a finite number >= {low:g}", f"number >= {low:g}")


def _at_least(kind: Callable[[str], N], low: float, expected: str, name: str) -> Callable[[str], N]:
    """An argparse type: `kind(text)`, refused unless finite and >= `low` ("expected `expected`, got ...")."""

    def parse(text: str) -> N:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        finite = not isinstance(value, float) or math.isfinite(value)  # an int is (math.isfinite overflows on 10**400)
        if not (finite and value >= low):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {value!r}")
        return value

    parse.__name__ = name  # what argparse names the type in its messages
    return parse


def check_out_folder(flag: str, path: str) -> None:
    """Refuse, in one `CliError` line, an output path (`flag`'s value) whose folder does not exist."""
    folder = Path(path).resolve().parent
    if not folder.is_dir():
        raise CliError(f"{flag} {path!r}: folder {str(folder)!r} does not exist")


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
