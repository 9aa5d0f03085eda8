"""Every command and Python block in the README and the docs pages its measurements moved to runs as written.

The documents' fenced ```bash and ```python blocks and their inline commands
(code spans starting with `oscid`, `python`, `bash` or `pip`) are extracted;
`test_every_readme_command_has_a_test` fails when the README's commands and
README_FAST | README_SLOW below differ, `test_every_docs_command_has_a_test`
the same for the pages (`PAGES`) and DOCS_SLOW. FAST commands and the Python
blocks run in the default suite, in a scratch folder (holding a copy of
`examples/` when the command names it); SLOW ones (full benchmarks, installs,
the scripts that set up `.venv` from nothing) run as written under
`-m slow`, each in a fresh copy of the repository. `oscid bench` also runs in
the default suite with a tiny budget, through its documented flags. A
command on files of a package from the registries that is not a dependency
(`NEEDS`: the UR5 URDF of example-robot-data) is skipped, saying so, where
that package is not installed. The README is at most `MAX_README_LINES` lines.
"""

from __future__ import annotations

import importlib.metadata
import os
import re
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: The pages the README's measurements and long explanations live in (their commands run too).
PAGES = tuple(ROOT / "docs" / f"{name}.md" for name in ("results", "arms", "baselines", "realism", "speed", "envs"))
DOCUMENTS = (README, *PAGES)
PROGRAMS = ("oscid", "python", "bash", "pip")
MAX_README_LINES = 300
IDENTIFY = "oscid identify examples/arm.xml --budget 12 --out result.json"
#: A published URDF as shipped (its printed table and figure in the README are the figure `identify-ur5`).
IDENTIFY_UR5 = (
    """oscid identify "$(python -c 'import sysconfig; print(sysconfig.get_path("purelib"))')"""
    """/cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf" --budget 12 --out ur5.json"""
)
#: Commands that read a package's files which the project does not depend on: skipped where it is not installed.
NEEDS = {IDENTIFY_UR5: "example-robot-data", "python benchmarks/arm_third_party.py": "robosuite"}

#: The README's commands run as written in the default suite.
README_FAST = {"oscid sweep --env OscId-1dof 1.2 1.1 1.01 0.99", "oscid --version", IDENTIFY, IDENTIFY_UR5}
#: The README's commands run as written under -m slow (seconds to an hour each).
README_SLOW = {
    "bash scripts/bench.sh",
    "bash scripts/test.sh",
    "bash scripts/test.sh -m slow",
    "oscid bench",
    "python scripts/figures.py --list",  # seconds, but from the repository's root (tests/test_figures.py runs it)
    "oscid identify examples/arm.xml --budget 12 --env-option randomize=0.2 --seed 3",
    "pip install -e .",
    "pip install example-robot-data",
    'pip install -c constraints.txt -e ".[rl,ls]"',
    'pip install -c constraints.txt -e ".[all]"',
}
#: The pages' commands not in the README, run as written under -m slow (minutes to an hour each).
DOCS_SLOW = {
    "oscid bench --strategies grid bisection cmaes random least-squares mujoco-sysid rl-ppo rl-sac",
    "oscid bench --strategies bisection grid least-squares --envs OscId-1dof OscId-3dof",
    "python benchmarks/throughput.py --quick",
    "python benchmarks/throughput_arms.py --engines",
    "bash scripts/bench.sh --engine compiled",
    "oscid bench --engine compiled",
    "python -m search.bench --strategies grid cmaes random --envs OscId-3dof --budget 10000 --engine compiled",
    "python benchmarks/friction_boundary.py",
    "python benchmarks/random_actions.py",
    "python benchmarks/arm_fall_rule.py",
    "python benchmarks/any_arm.py",
    "python benchmarks/response_estimators.py OscId-3dof --noise 1e-4 --budget 10",
    "python -m search.bench --strategies bisection grid cmaes random --envs OscId-ur5e OscId-iiwa14"
    " --budget 100 --seeds 3",
    "oscid bench --strategies response-fit response-fit-friction secant --envs OscId-1dof OscId-3dof",
    "python -m search.bench --strategies response-fit least-squares --envs OscId-ur5e OscId-iiwa14"
    " --seeds 3 --budget 12",
    "python -m search.bench --strategies response-fit bisection --envs OscId-ur5e OscId-iiwa14"
    " --seeds 3 --budget 30 --noise 1e-4",
    "oscid bench --strategies least-squares --envs OscId-ur5e OscId-iiwa14 --seeds 3 --budget 30 --workers 2",
    "python benchmarks/arm_noise_coverage.py",
    "python benchmarks/arm_noise_sensitivity.py",
    "python benchmarks/arm_curves.py --seeds 3 --budget 30",
    "python benchmarks/arm_third_party.py",
    "python benchmarks/arm_urdf.py",
    "python -m baselines.searcher_train --env OscIdSearch-1dof --session-length 12 --experiments 100000 --rounds 8"
    " --step-quantile 0.2 --seed 0 --out baselines/searchers/oscidsearch_1dof.npz",
    "python -m baselines.searcher_train --env OscIdSearch-3dof --session-length 30 --experiments 100000 --rounds 5"
    " --step-quantile 0.05 --standoff 1e-4 --reference last-standing --seed 0"
    " --out baselines/searchers/oscidsearch_3dof.npz",
    "python -m baselines.learn_to_search evaluate --env OscIdSearch-1dof --session-length 12 --eval-robots 30"
    " --eval-seed-base 1000000 --json out.json",
    "python -m baselines.learn_to_search evaluate --env OscIdSearch-3dof --session-length 30 --eval-robots 30"
    " --eval-seed-base 1000000 --engine compiled --json out.json",
    "python -m baselines.learn_to_search curves --out docs/searcher_training.png --json"
    " docs/searchers/eval_1dof_1000000.json docs/searchers/eval_3dof_compiled_1000000.json",
}
FAST = README_FAST
SLOW = README_SLOW | DOCS_SLOW
PIP = sorted(c for c in SLOW if c.startswith("pip "))


def _fences(text: str, lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", text, flags=re.S | re.M)


def python_blocks() -> list[tuple[str, str]]:
    """(where, code) of every Python block of the documents, `where` as `docs/arms.md:1` (the block's index)."""
    return [
        (f"{doc.relative_to(ROOT)}:{i}", code)
        for doc in DOCUMENTS
        for i, code in enumerate(_fences(doc.read_text(encoding="utf-8"), "python"))
    ]


def commands(document: Path = README) -> list[str]:
    """A document's commands, in order, without duplicates or trailing comments."""
    text = document.read_text(encoding="utf-8")
    found = []
    for block in _fences(text, "bash"):
        for line in block.splitlines():
            line = line.split(" #", 1)[0].strip()
            if line and not line.startswith("#"):
                found.append(line)
    prose = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
    for span in re.findall(r"`([^`]+)`", prose.replace("\n", " ")):
        span = " ".join(span.split())
        if span.split()[0] in PROGRAMS and len(span.split()) > 1 and "..." not in span:
            found.append(span)
    return list(dict.fromkeys(found))


def shell_env(venv_bin: Path | None = None) -> dict[str, str]:
    """The environment a reader's shell would have: this venv's bin first on PATH, the checkout importable."""
    bin_dir = str(venv_bin or Path(sys.executable).parent)
    return {**os.environ, "PATH": bin_dir + os.pathsep + os.environ.get("PATH", ""), "PYTHONPATH": str(ROOT)}


def run(command: str, cwd: Path, *, env: dict[str, str] | None = None, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", "-c", command], cwd=cwd, env=env or shell_env(), capture_output=True, text=True, timeout=timeout
    )


def fresh_copy(tmp_path: Path) -> Path:
    """The working tree as a fresh clone would have it: no .venv, no results, no caches."""
    out = tmp_path / "clone"
    caches = ("__pycache__", ".pytest_cache", ".mypy_cache", ".ruff_cache", ".hypothesis", "*.egg-info")
    ignore = shutil.ignore_patterns(".git", ".venv", "results", *caches)
    shutil.copytree(ROOT, out, ignore=ignore)
    return out


def figure_commands() -> set[str]:
    """The commands the figure blocks name: `python scripts/figures.py` runs each as written (tests/test_figures.py)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("figures", ROOT / "scripts" / "figures.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["figures"] = module
    spec.loader.exec_module(module)
    named = {c for f in module.FIGURES for c in f.commands}
    return named | {f"python scripts/figures.py --only {f.name}" for f in module.FIGURES}


def _untested_and_gone(found: list[str], listed: set[str]) -> dict[str, list[str]]:
    figures = figure_commands() & set(found)
    found = [c for c in found if c not in figures or c in listed]
    return {"untested": sorted(set(found) - listed), "gone": sorted(listed - set(found))}


def test_every_readme_command_has_a_test() -> None:
    assert _untested_and_gone(commands(README), README_FAST | README_SLOW) == {"untested": [], "gone": []}


def test_every_docs_command_has_a_test() -> None:
    """The pages' commands are the README's or DOCS_SLOW's; each of DOCS_SLOW is on a page."""
    found = [c for page in PAGES for c in commands(page) if c not in README_FAST | README_SLOW]
    assert _untested_and_gone(found, DOCS_SLOW) == {"untested": [], "gone": []}


def test_the_readme_is_at_most_300_lines() -> None:
    assert len(README.read_text(encoding="utf-8").splitlines()) <= MAX_README_LINES


def test_the_python_blocks_are_the_known_ones() -> None:
    assert [where for where, _ in python_blocks()] == [
        "README.md:0",
        "docs/arms.md:0",
        "docs/envs.md:0",
        "docs/envs.md:1",
    ]


# The frames block renders and writes a 60-frame GIF (about 10 s): under -m slow, to keep the default suite short.
@pytest.mark.parametrize(
    ("where", "code"),
    [
        pytest.param(where, code, id=where, marks=[pytest.mark.slow] if "save_animation" in code else [])
        for where, code in python_blocks()
    ],
)
def test_python_block_runs_as_written(where: str, code: str, tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=shell_env(), capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    if "save_animation" in code:
        assert (tmp_path / "run.gif").stat().st_size > 1000 and (tmp_path / "run.png").stat().st_size > 10_000
    elif "hangs at q = 0" in code:  # the arm that hangs at q = 0 stands up from the stretched-up start
        assert proc.stdout.startswith("least squares from stretched up") and "[3.141593, 0.0]" in proc.stdout
    else:  # a standing experiment, then one that falls: the reward is the graded fall penalty
        standing, fallen = proc.stdout.strip().splitlines()
        reward, fall_step = fallen.split()
        assert float(reward) == pytest.approx(-100 * (2 - int(fall_step) / 5000)), fallen


def _mask_exponents(text: str) -> str:
    """Numbers in e-notation (the stds and errors at round-off) as `*`; everything else as printed."""
    return re.sub(r"-?\d\.\d+e[+-]\d+", "*", text)


def readme_output_of(command: str) -> str:
    """The ```text block the README shows as `command`'s output: the one after the bash block naming it."""
    text = README.read_text(encoding="utf-8")
    after = text[text.index(command) :]
    blocks = re.findall(r"^```text\n(.*?)^```", after, flags=re.S | re.M)
    return blocks[0]


def skip_unless_installed(command: str) -> None:
    """Skip `command` where a package it needs (`NEEDS`) is not installed, naming it and how to get it."""
    needs = NEEDS.get(command)
    if needs is not None:
        try:
            importlib.metadata.version(needs)
        except importlib.metadata.PackageNotFoundError:
            pytest.skip(f"needs {needs}, which is not installed (pip install {needs}; not a dependency)")


@pytest.mark.parametrize("command", sorted(FAST))
def test_fast_command_runs_as_written(command: str, tmp_path: Path) -> None:
    skip_unless_installed(command)
    if "examples/" in command:
        shutil.copytree(ROOT / "examples", tmp_path / "examples")
    proc = run(command, tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    if "sweep" in command:
        assert len(proc.stdout.strip().splitlines()) >= 5  # a header and one row per factor vector
    elif command == IDENTIFY:  # what the README says it prints; the result and its figure written
        rows = [line.split() for line in proc.stdout.splitlines()]
        assert rows[1:4] == [
            ["turret", "-", "inf", "unseen"],
            ["upper", "1.000000", rows[2][2], "identified"],
            ["fore", "1.000000", rows[3][2], "identified"],
        ], proc.stdout
        assert "experiments 3, falls 0" in proc.stdout
        assert (tmp_path / "result.json").stat().st_size > 100 and (tmp_path / "result.png").stat().st_size > 1000
    elif command == IDENTIFY_UR5:  # the output the README shows (its figures block), round-off aside
        assert _mask_exponents(proc.stdout) == _mask_exponents(readme_output_of(IDENTIFY_UR5)), proc.stdout
        assert (tmp_path / "ur5.json").stat().st_size > 100 and (tmp_path / "ur5.png").stat().st_size > 1000
    else:
        assert proc.stdout.startswith("oscid 0.")


def test_bench_runs_with_a_tiny_budget(tmp_path: Path) -> None:
    """`oscid bench` through its documented flags (--budget, --seeds, --envs, --strategies, --out)."""
    out = tmp_path / "bench.csv"
    proc = run(
        f"oscid bench --envs OscId-1dof --strategies bisection random --seeds 1 --budget 4 --out {out}",
        tmp_path,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert out.exists() and (tmp_path / "bench.md").exists() and (tmp_path / "bench_error.png").exists()
    assert len(out.read_text().splitlines()) == 3  # header and two runs


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("OSCID_README_TEST") == "1", reason="inside a README command already")
@pytest.mark.parametrize("command", sorted(SLOW - set(PIP)))
def test_slow_command_runs_as_written(command: str, tmp_path: Path) -> None:
    """Each in a fresh copy; `bash scripts/*.sh` set up `.venv` there from nothing (network, minutes)."""
    skip_unless_installed(command)
    clone = fresh_copy(tmp_path)
    env = {**shell_env(), "OSCID_README_TEST": "1", "PYTHONPATH": str(clone)}
    proc = run(command, clone, env=env, timeout=4 * 3600)
    assert proc.returncode == 0, (proc.stdout[-2000:], proc.stderr[-3000:])


@pytest.mark.slow
def test_pip_install_lines_run_as_written_without_deprecation_warnings(tmp_path: Path) -> None:
    """In a new venv that sees this one's packages (so nothing large is downloaded; the build backend is)."""
    clone = fresh_copy(tmp_path)
    venv = tmp_path / "venv"
    subprocess.run([getattr(sys, "_base_executable", sys.executable), "-m", "venv", str(venv)], check=True)
    site = next(venv.glob("lib/python*/site-packages"))
    (site / "outer.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {**shell_env(venv / "bin")}
    env.pop("PYTHONPATH")
    for command in PIP:
        proc = run(command, clone, env=env, timeout=1800)
        assert proc.returncode == 0, (command, proc.stderr[-3000:])
    verbose = run("pip install -v --no-deps -e .", clone, env=env, timeout=1800)
    assert verbose.returncode == 0 and "deprecated" not in verbose.stdout + verbose.stderr, verbose.stdout[-3000:]
    assert "Package would be ignored" not in verbose.stdout + verbose.stderr, verbose.stdout[-3000:]  # no discovery box
    quiet = run("pip install -q --no-deps -e .", clone, env=env, timeout=1800)
    assert quiet.returncode == 0 and "****" not in quiet.stdout + quiet.stderr, quiet.stderr[-3000:]  # no warning box
    check = run("python -c 'import osc_env; print(osc_env.__file__)'", tmp_path, env=env, timeout=300)
    assert check.stdout.strip() == str(clone / "osc_env" / "__init__.py"), check


def test_the_published_urdf_command_is_the_figure_that_prints_its_output() -> None:
    """The README's UR5 line is the command `scripts/figures.py` runs for the block shown under it."""
    assert IDENTIFY_UR5 in figure_commands()
    block = README.read_text(encoding="utf-8").split("<!-- figures:identify-ur5 -->")[1]
    assert readme_output_of(IDENTIFY_UR5) in block  # the output shown is the figure's
