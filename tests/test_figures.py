"""The README's and docs' figure tables: each between its markers, headed by the command that printed it.

The default run checks the markers and the mechanism (no experiment runs); `-m slow` reruns the cheap
figures with `python scripts/figures.py --check --cost cheap`, which fails on any difference.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import figures_module

ROOT = Path(__file__).resolve().parents[1]


_figures = figures_module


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
        assert "|---" in body or body.startswith("```text\n"), f.name  # a table, or a command's printed output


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


def test_the_renderers_on_tiny_runs(tmp_path: Path) -> None:
    """Each kind of figure from two-experiment runs: the bench's tables, its whole .md, a per-body and a
    condition table (the numbers are the runs' own: read back from their CSV)."""
    import csv

    figures = _figures()
    tiny = ("--seeds", "1", "--budget", "2", "--env-option", "steps=200", "--workers", "1")
    arm = figures.Bench(("--strategies", "random", "--envs", "OscId-ur5e", *tiny))
    chain = figures.Bench(("--strategies", "random,grid", "--envs", "OscId-1dof", *tiny))
    damped = figures.Bench(
        ("--strategies", "random,grid", "--envs", "OscId-1dof", *tiny, "--env-option", "damping=0.1")
    )
    runner = figures.Runner(tmp_path, write_figures=False)
    tables = figures.bench_tables(chain)(runner)
    assert tables.startswith("#### OscId-1dof, budget 2 experiments per run") and "| grid | 1 |" in tables
    assert "Max gravity error:" not in tables  # the closing note is left out
    assert figures.bench_markdown(chain)(runner).startswith("# Benchmark: random, grid on OscId-1dof\n\n2 runs")
    bodies = figures.per_factor(arm, "OscId-ur5e", "UR5e")(runner).splitlines()
    (row,) = [r for r in csv.DictReader((next(tmp_path.glob("*ur5e*")) / "bench.csv").open())]
    assert bodies[0].startswith("| UR5e | falls | ") and bodies[0].endswith("(unseen) |")
    assert bodies[2].startswith(f"| random | {row['falls']} | ")
    conditions = figures.condition_table([("none", chain), ("damping 0.1", damped)], [("grid", "OscId-1dof")])(runner)
    lines = conditions.splitlines()
    assert lines[0] == "| condition | grid 1-DOF |" and lines[2].startswith("| none | ") and len(lines) == 4


def test_a_figure_whose_package_is_missing_is_skipped_in_one_line(monkeypatch, capsys) -> None:
    """A fresh clone without example-robot-data: `--check --cost cheap` passes, the UR5 figure skipped, said so in
    one line naming the package and how to install it; nothing runs and nothing is written."""
    import importlib.metadata

    figures = _figures()
    real = importlib.metadata.version

    def version(name: str) -> str:
        if name == "example-robot-data":
            raise importlib.metadata.PackageNotFoundError(name)
        return real(name)

    monkeypatch.setattr(importlib.metadata, "version", version)

    def boom(runner: object) -> str:
        raise AssertionError("a skipped figure ran")

    skipped = [dataclasses.replace(f, render=boom) if f.name == "identify-ur5" else f for f in figures.FIGURES]
    monkeypatch.setattr(figures, "FIGURES", skipped)
    readme = (ROOT / "README.md").read_bytes()
    assert figures.main(["--check", "--only", "identify-ur5"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [
        "figures: identify-ur5 skipped: it needs example-robot-data, which is not installed "
        "(pip install example-robot-data; not a dependency of the project)",
        "figures: 0 regenerated, changed: none; skipped (a package not installed): identify-ur5",
    ]
    assert (ROOT / "README.md").read_bytes() == readme
    listed = subprocess.run(
        [sys.executable, "scripts/figures.py", "--list", "--only", "identify-ur5"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    assert (
        listed.stdout.startswith("identify-ur5")
        and "README.md (needs example-robot-data): oscid identify" in listed.stdout
    )


def test_check_masks_round_off_in_printed_output_too() -> None:
    """In a command's printed text block numbers below ROUNDOFF are bounds; larger ones are compared as printed."""
    figures = _figures()
    text = "```text\nupper 1.000000 6.74e-13 identified\nerror 3.8e-08; measured 4.81e-11\n```\nafter 1e-12"
    assert figures.mask_roundoff(text) == (
        "```text\nupper 1.000000 <1e-10 identified\nerror 3.8e-08; measured <1e-10\n```\nafter 1e-12"
    )
    assert figures.mask_roundoff(text.replace("3.8e-08", "3.9e-08")) != figures.mask_roundoff(text)
