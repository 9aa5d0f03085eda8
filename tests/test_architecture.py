"""The import graph: no cycles among the project's modules, imports run one way, and the search interface is light.

The graph is read from the source with `ast` (every import, at module level
or inside a function, except under `if TYPE_CHECKING:`), so a lazy import
that only hides a cycle at run time still counts.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("osc_env", "oscid", "search", "baselines")

#: The layers, bottom up, as folder prefixes: a module may import its own layer and the ones below it.
LAYERS = (
    ("core", ("osc_env.core", "oscid.options")),
    ("physics", ("osc_env.plant", "osc_env.chain", "osc_env.arm")),
    ("envs", ("osc_env.envs", "osc_env.plotting", "osc_env")),
    ("search", ("search",)),
    ("baselines", ("baselines",)),
    ("command line", ("oscid",)),
)


def layer_of(name: str) -> int:
    """The index in LAYERS of the most specific prefix that holds `name`."""
    best, depth = -1, -1
    for k, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (name == p or name.startswith(p + ".")) and p.count(".") > depth:
                best, depth = k, p.count(".")
    assert best >= 0, name
    return best


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def imports_of(path: Path, name: str) -> set[str]:
    """Absolute names of every module `path` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def graph() -> dict[str, set[str]]:
    """Project module -> project modules it imports (a submodule's import of its own package excluded)."""
    mods = project_modules()
    out: dict[str, set[str]] = {}
    for name, path in mods.items():
        targets = {t for t in imports_of(path, name) if t in mods and t != name}
        out[name] = {t for t in targets if not name.startswith(t + ".")}
    return out


def external_imports(name: str) -> set[str]:
    """Top-level names of the non-project modules `name` imports."""
    path = project_modules()[name]
    return {t.split(".")[0] for t in imports_of(path, name)} - set(PACKAGES)


def find_cycle(g: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(u: str) -> list[str] | None:
        state[u] = 1
        stack.append(u)
        for v in sorted(g.get(u, ())):
            if state.get(v) == 1:
                return stack[stack.index(v) :] + [v]
            if v not in state:
                found = dfs(v)
                if found:
                    return found
        stack.pop()
        state[u] = 2
        return None

    for u in sorted(g):
        if u not in state:
            found = dfs(u)
            if found:
                return found
    return None


def test_the_graph_sees_every_package() -> None:
    g = graph()
    assert {"osc_env.chain.experiment", "osc_env.chain.batch", "search.base", "search.bench.cli", "oscid.cli"} <= set(g)
    assert "osc_env.chain.batch" in g["osc_env.chain.experiment"]  # the checker does find edges


def test_no_import_cycles() -> None:
    assert find_cycle(graph()) is None


def test_the_checker_finds_a_cycle() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_imports_run_one_way() -> None:
    """Every import goes to the importer's own layer or one below it (core, physics, envs, search, baselines, cli)."""
    g = graph()
    up = {(m, t) for m, ts in g.items() for t in ts if layer_of(t) > layer_of(m)}
    assert not up, sorted(up)


def test_the_layer_checker_sees_an_upward_import() -> None:
    assert layer_of("osc_env.chain.batch") < layer_of("search.base") < layer_of("oscid.cli")
    assert layer_of("oscid.options") < layer_of("osc_env.chain.batch")
    assert layer_of("osc_env.envs.chain") > layer_of("osc_env.arm.model")


def test_physics_never_imports_gymnasium() -> None:
    physics = [m for m in graph() if layer_of(m) <= 1]
    assert len(physics) > 15
    assert not [m for m in physics if "gymnasium" in external_imports(m)]


def test_osc_env_never_imports_search_baselines_or_the_cli() -> None:
    """An `ast` walk of every module of osc_env, at any level (functions included): no exemption."""
    g = graph()
    bad = {
        m: sorted(t for t in ts if t.startswith(("search", "baselines", "oscid")))
        for m, ts in g.items()
        if m.startswith("osc_env")
    }
    assert not {m: ts for m, ts in bad.items() if ts}


def test_search_never_imports_baselines_or_the_cli() -> None:
    g = graph()
    bad = {
        m: sorted(t for t in ts if t.startswith("baselines") or (t.startswith("oscid") and t != "oscid.options"))
        for m, ts in g.items()
        if m.startswith("search")
    }
    assert not {m: ts for m, ts in bad.items() if ts}


LIGHT = """
import sys
import {module}
heavy = sorted(m for m in ("mujoco", "gymnasium", "cma", "torch", "cvxpy") if m in sys.modules)
print(",".join(heavy))
"""


@pytest.mark.parametrize(
    "module",
    ["search.base", "search.registry", "search.strategies.random_search", "osc_env", "osc_env.core.scoring"],
)
def test_the_search_interface_is_light(module: str) -> None:
    """Importing it in a fresh interpreter loads neither MuJoCo nor Gymnasium (nor any strategy's extra)."""
    out = subprocess.run(
        [sys.executable, "-c", LIGHT.format(module=module)], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "", f"import {module} loaded {out.stdout.strip()}"


def test_listing_strategies_imports_none_of_them() -> None:
    code = (
        "import sys\nfrom search.registry import STRATEGIES, names\n"
        "assert 'grid' in STRATEGIES and 'least-squares' in names() and len(STRATEGIES) >= 8\n"
        "print(sorted(m for m in sys.modules if m.startswith(('search.strategies.', 'baselines'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_registering_the_envs_happens_when_gymnasium_arrives() -> None:
    """`import osc_env` before or after `import gymnasium`: the ids are there either way."""
    for first, second in (("osc_env", "gymnasium"), ("gymnasium", "osc_env")):
        code = f"import {first}, {second}\nimport gymnasium as gym\nprint('OscId-3dof' in gym.registry)"
        out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
        assert out.stdout.strip() == "True", (first, second)


def test_no_search_module_over_400_lines() -> None:
    long = {n: len(p.read_text().splitlines()) for n, p in project_modules().items() if n.startswith("search")}
    assert max(long.values()) <= 400, {n: k for n, k in long.items() if k > 400}
