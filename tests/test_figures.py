"""The README's and docs' figure tables: each between its markers, headed by the command that printed it.

The default run checks the markers and the mechanism (no experiment runs); `-m slow` reruns the cheap
figures with `python scripts/figures.py --check --cost cheap`, which fails on any difference.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _figures():
    spec = importlib.util.spec_from_file_location("figures", ROOT / "scripts" / "figures.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["figures"] = module
    spec.loader.exec_module(module)
    return module


def test_every_figure_has_one_block_headed_by_its_commands() -> None:
    figures = _figures()
    names = [f.name for f in figures.FIGURES]
    assert len(names) == len(set(names))
    for f in figures.FIGURES:
        text = (ROOT / f.path).read_text(encoding="utf-8")
        assert text.count(f"<!-- figures:{f.name} -->") == 1 and text.count(f"<!-- /figures:{f.name} -->") == 1
        i, j = figures.marker_span(text, f.name)
        lines = text[i:j].splitlines()
        body = "\n".join(lines[3:-1])  # after the marker, the "Printed by" line and a blank line
        assert text[i:j] == figures.block(f, body), f.name  # the head names the figure's current commands
        assert "|---" in body, f.name  # a table


def test_wall_time_is_the_only_column_the_check_ignores() -> None:
    figures = _figures()
    table = "| strategy | seeds | wall s: median |\n|---|---|---|\n| grid | 3 | 2.6 |\n\nafter | x |"
    assert (
        figures.mask_wall(table)
        == "| strategy | seeds | wall s: median |\n|---|---|---|\n| grid | 3 | * |\n\nafter | x |"
    )
    other = table.replace("| 3 |", "| 4 |")
    assert figures.mask_wall(other) != figures.mask_wall(table)


def test_list_names_every_figure_with_its_cost() -> None:
    proc = subprocess.run(
        [sys.executable, "scripts/figures.py", "--list"], cwd=ROOT, capture_output=True, text=True, check=True
    )
    listed = [line.split()[0:2] for line in proc.stdout.splitlines()]
    assert [name for name, _ in listed] == [f.name for f in _figures().FIGURES]
    assert {cost for _, cost in listed} <= {"cheap", "slow", "long"} and ["response-fit-noiseless", "cheap"] in listed


# slow: reruns the cheap figures' benchmarks (about 30 s on 2 cores)
@pytest.mark.slow
def test_the_cheap_figures_are_current() -> None:
    proc = subprocess.run(
        [sys.executable, "scripts/figures.py", "--check", "--cost", "cheap"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
