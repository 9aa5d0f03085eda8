"""Env options given as text (`KEY=VALUE` on a command line), shared by `oscid sweep` and `oscid bench`."""

from __future__ import annotations

import argparse
import json
from typing import Any


def env_option(text: str) -> tuple[str, Any]:
    """One `KEY=VALUE` env option (an argparse type); VALUE is JSON when it parses, else the string."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key.strip(), value
