"""pyproject.toml against the tree: the package list, the base dependencies and the extras the code names."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_the_package_list_is_every_package_in_the_tree() -> None:
    """Listed explicitly, data folders too (setuptools warns about a folder it would leave out); a new subpackage
    or data folder must be added to it."""
    found = sorted(
        ".".join(d.relative_to(ROOT).parts)
        for top in ("osc_env", "oscid", "search", "baselines")
        for d in [ROOT / top, *(ROOT / top).rglob("*")]
        if d.is_dir() and d.name != "__pycache__" and any(f.is_file() for f in d.iterdir())
    )
    assert sorted(PYPROJECT["tool"]["setuptools"]["packages"]) == found
    data = PYPROJECT["tool"]["setuptools"]["package-data"]
    for package in found:
        files = [f for f in (ROOT / package.replace(".", "/")).iterdir() if f.is_file() and f.suffix != ".py"]
        if not (ROOT / package.replace(".", "/") / "__init__.py").exists():
            assert package in data and files, package  # a data folder ships its files


def test_the_default_strategies_need_only_the_base_install() -> None:
    """scipy (response-fit, the objective's kinematics) is a base dependency; each extra the registry names exists."""
    from search import registry
    from search.bench.cli import DEFAULT_STRATEGIES

    base = {re.split(r"[<>=\[ ;]", d)[0].lower() for d in PYPROJECT["project"]["dependencies"]}
    assert "scipy" in base
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert set(registry.EXTRAS.values()) | {"ray"} <= set(extras)
    assert set(registry.EXTRA_MODULES) == set(registry.EXTRAS.values()) | {"ray"}
    needing = [s for s in DEFAULT_STRATEGIES if s in registry.EXTRAS]
    assert needing == ["least-squares"]  # the one default refused, by name, on the base install
