"""Regenerate every figure table of the README and docs/ from the code, between markers.

    python scripts/figures.py                  # every figure (the long ones take an hour or more)
    python scripts/figures.py --only bench-arms --only bench-long
    python scripts/figures.py --check --only friction-boundary   # rerun, compare, change nothing
    python scripts/figures.py --list           # names, what each runs, and what it costs

Each figure is written between `<!-- figures:NAME -->` and `<!-- /figures:NAME -->`
in its file, headed by the command that printed it. A figure is one or more
`oscid bench` runs (rendered with the benchmark's own table code,
`search.bench.report.summarize`, or as a per-factor or a condition table from
the same results), a `benchmarks/*.py` script's printed table, or what a
README command prints (`oscid identify` on a published URDF, with its figure).
Runs go to a fresh temporary folder unless `--cache DIR` names one to resume from.
A figure that reads files of a package from the registries that is not a
dependency of the project (`Figure.needs`: example-robot-data, robosuite) is
skipped with one line saying so when that package is not installed.

`--check` compares instead of writing: wall-clock columns (`wall s`) are
masked, and so are numbers at round-off level (`mask_roundoff`: below
`ROUNDOFF`, 1e-10, in any cell or printed line, and below `CORIOLIS_ROUNDOFF`, 1e-6, in a
Coriolis column; they are compared as bounds, "< 1e-10", because their
digits differ between CPUs, and a real change of an error, which is
larger than these by orders of magnitude, still shows); everything else must
match to the character (the runs are deterministic); it exits 1 and prints
a diff of the masked tables on a difference. Every figure's markers are
checked before anything runs (one start and one end marker, in that order,
once each in its file): a bad one exits 2 at once. Figures are
`cheap` (under a minute on 2 cores), `slow` (minutes) or `long` (an hour or
more: the RL and `mujoco.sysid` baselines); `tests/test_figures.py` reruns the
cheap ones under `-m slow`.
"""

from __future__ import annotations

import argparse
import difflib
import hashlib
import importlib.metadata
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from search.bench.cli import build_parser  # noqa: E402
from search.bench.plan import DEFAULT_STRATEGIES, make_plan  # noqa: E402
from search.bench.record import RunRecord  # noqa: E402
from search.bench.report import summarize  # noqa: E402
from search.bench.store import atomic_path, atomic_write, load_records, sidecar_paths  # noqa: E402

NOTE_START = "\n\nMax gravity error: max over gravity factors"


@dataclass(frozen=True)
class Bench:
    """One `oscid bench` run, by its flags; `figures` copies its plots into docs/."""

    flags: tuple[str, ...]
    figures: tuple[tuple[str, str], ...] = ()  # (sidecar name, destination under the repository)

    @property
    def command(self) -> str:
        return " ".join(["oscid bench", *(shlex.quote(f) for f in self.flags)])

    @property
    def strategies(self) -> list[str]:
        return _flag_values(self.flags, "--strategies") or list(DEFAULT_STRATEGIES)

    @property
    def envs(self) -> list[str]:
        return _flag_values(self.flags, "--envs") or ["OscId-1dof", "OscId-2dof", "OscId-3dof"]


def _flag_values(flags: Sequence[str], flag: str) -> list[str]:
    if flag not in flags:
        return []
    out = []
    for f in flags[flags.index(flag) + 1 :]:
        if f.startswith("--"):
            break
        out.extend(v for v in f.split(",") if v)
    return out


class Runner:
    """Runs each bench once per invocation (figures share runs), into `cache`."""

    def __init__(self, cache: Path, write_figures: bool) -> None:
        self.cache, self.write_figures = cache, write_figures
        self.done: dict[Bench, list[RunRecord]] = {}

    def records(self, bench: Bench) -> list[RunRecord]:
        if bench not in self.done:
            from search.bench.cli import main as bench_main

            out = self.cache / cache_folder(bench) / "bench.csv"
            out.parent.mkdir(parents=True, exist_ok=True)
            plots = [] if bench.figures and self.write_figures else ["--no-plots"]
            start = time.perf_counter()
            code = bench_main([*bench.flags, "--out", str(out), "--quiet", *plots])
            if code != 0:
                raise SystemExit(f"figures: {bench.command} exited {code}")
            print(f"figures: {bench.command}: {time.perf_counter() - start:.0f} s", file=sys.stderr)
            if bench.figures and self.write_figures:
                paths = sidecar_paths(out)
                for name, dest in bench.figures:
                    data = paths[name].read_bytes()  # type: ignore[literal-required]
                    with atomic_path(ROOT / dest) as tmp:
                        tmp.write_bytes(data)
            # The runs this bench plans, by key (a `--cache` folder may hold others: never mix them in).
            wanted = {
                spec.key for spec in make_plan(build_parser().parse_args([*bench.flags, "--out", str(out)])).specs
            }
            self.done[bench] = [r for k, r in load_records(out)[1].items() if k in wanted]
        return self.done[bench]


def cache_folder(bench: Bench) -> str:
    """The bench's folder under the cache: its flags as a readable slug, and a digest of them, so that two
    benches whose slugs agree (punctuation, or a long tail cut off) never share a results file."""
    slug = re.sub(r"[^A-Za-z0-9]+", "_", " ".join(bench.flags)).strip("_")[:100] or "defaults"
    return f"{slug}-{hashlib.sha256(repr(bench.flags).encode()).hexdigest()[:12]}"


Render = Callable[[Runner], str]


@dataclass(frozen=True)
class Figure:
    name: str
    path: str  # the file holding its markers, relative to the repository
    cost: str  # cheap, slow or long
    commands: tuple[str, ...]
    render: Render = field(repr=False)
    #: Distributions on the registries whose files the figure reads and the project does not depend on.
    needs: tuple[str, ...] = ()


def missing(figure: Figure) -> str | None:
    """The one line saying `figure` is skipped because a package it needs is not installed; None when it runs."""
    absent = []
    for name in figure.needs:
        try:
            importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            absent.append(name)
    if not absent:
        return None
    return (
        f"figures: {figure.name} skipped: it needs {', '.join(absent)}, which "
        f"{'is' if len(absent) == 1 else 'are'} not installed (pip install {' '.join(absent)}; "
        "not a dependency of the project)"
    )


def bench_tables(bench: Bench, *, envs: Sequence[str] | None = None, prefix: str = "", level: str = "####") -> Render:
    """The benchmark's own tables (`summarize`), one per env, headings at `level`, without the closing note."""

    def render(runner: Runner) -> str:
        records = [r for r in runner.records(bench) if envs is None or r.spec.env in envs]
        text = summarize(records, envs=bench.envs, strategies=bench.strategies).split(NOTE_START)[0]
        return re.sub(r"^### ", f"{level} {prefix}", text, flags=re.M).strip() + "\n"

    return render


def bench_markdown(bench: Bench) -> Render:
    """The whole `bench.md` the run writes (title, counts, tables, note)."""

    def render(runner: Runner) -> str:
        records = runner.records(bench)
        seeds = max(r.spec.seed for r in records) + 1
        table = summarize(records, envs=bench.envs, strategies=bench.strategies)
        return (
            f"# Benchmark: {', '.join(bench.strategies)} on {', '.join(bench.envs)}\n\n"
            f"{len(records)} runs, seeds 0..{seeds - 1}.\n\n{table}"
        )

    return render


def per_factor(bench: Bench, env: str, label: str) -> Render:
    """Median |f - 1| per factor over the seeds, per strategy, with the median falls; unscored factors last."""

    def render(runner: Runner) -> str:
        import gymnasium as gym

        import osc_env

        osc_env.register_envs()
        space = gym.make(env, **_options(bench)).unwrapped.experiment.space
        scored = [n for n, g in zip(space.names, space.gravity, strict=True) if g]
        other = [n for n in space.names if n not in scored]
        names = scored + other
        head = [label, "falls", *scored, *(f"{n} (unseen)" for n in other)]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        records = [r for r in runner.records(bench) if r.spec.env == env]
        for s in bench.strategies:
            rs = [r for r in records if r.spec.strategy == s]
            if not rs:
                continue
            cells = [s, f"{np.median([r.falls for r in rs]):.0f}"]
            for n in names:
                errs = [r.errors.get(n) for r in rs]
                cells.append("-" if any(e is None for e in errs) else f"{np.median(errs):.3f}")
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"

    return render


def _options(bench: Bench) -> dict[str, object]:
    from oscid.options import env_option

    flags = list(bench.flags)
    return dict(env_option(flags[i + 1]) for i, f in enumerate(flags) if f == "--env-option")


def condition_table(
    conditions: Sequence[tuple[str, Bench]], columns: Sequence[tuple[str, str]], *, falls: bool = False
) -> Render:
    """Rows: conditions (one bench each); columns: (strategy, env); cells: median over seeds of the max
    gravity error (and the median falls per run in parentheses)."""

    def render(runner: Runner) -> str:
        head = ["condition", *(f"{s} {e.removeprefix('OscId-').upper().replace('DOF', '-DOF')}" for s, e in columns)]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for label, bench in conditions:
            records = runner.records(bench)
            cells = [label]
            for s, e in columns:
                rs = [r for r in records if r.spec.strategy == s and r.spec.env == e]
                err = float(np.median([r.max_gravity_error for r in rs])) if rs else math.nan
                cell = f"{err:.1e}" if rs else "-"
                if falls and rs:
                    cell += f" ({np.median([r.falls for r in rs]):.0f})"
                cells.append(cell)
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"

    return render


def script_table(argv: Sequence[str]) -> Render:
    """The markdown table a `benchmarks/*.py` script prints (its lines that start with '|')."""

    def render(runner: Runner) -> str:
        proc = subprocess.run([sys.executable, *argv], cwd=ROOT, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise SystemExit(f"figures: {' '.join(argv)} exited {proc.returncode}: {proc.stderr[-2000:]}")
        return "".join(line + "\n" for line in proc.stdout.splitlines() if line.startswith("|"))

    return render


def printed(command: str, files: Sequence[tuple[str, str]] = (), image: tuple[str, str] | None = None) -> Render:
    """What a README command prints, as written (run by bash in a fresh folder, this Python's folder first on
    PATH, the checkout importable), in a text block; `files` are (written file, destination under the
    repository) copied when figures are written, `image` is (alt text, link) shown under the block."""

    def render(runner: Runner) -> str:
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
        with tempfile.TemporaryDirectory(prefix="figures-printed-") as tmp:
            proc = subprocess.run(
                ["bash", "-c", command], cwd=tmp, env=env, capture_output=True, text=True, check=False
            )
            if proc.returncode != 0:
                raise SystemExit(f"figures: {command} exited {proc.returncode}: {proc.stderr[-2000:]}")
            if runner.write_figures:
                for name, dest in files:
                    with atomic_path(ROOT / dest) as out:
                        shutil.copyfile(Path(tmp) / name, out)
        text = f"```text\n{proc.stdout.rstrip()}\n```\n"
        return text + (f"\n![{image[0]}]({image[1]})\n" if image else "")

    return render


# -- the figures ---------------------------------------------------------------------------------

DEFAULT = Bench((), figures=(("error_png", "docs/bench_error.png"), ("ecdf_png", "docs/bench_ecdf.png")))
ARMS = Bench(("--strategies", "bisection", "grid", "cmaes", "random", "--envs", "OscId-ur5e", "OscId-iiwa14"))
LONG = Bench(
    ("--strategies", "grid", "cmaes", "random", "--envs", "OscId-3dof", "--budget", "10000", "--engine", "compiled"),
    figures=(("error_png", "docs/bench_long_error.png"),),
)
RESPONSE_NOISELESS = Bench(("--strategies", "response-fit", "--budget", "10"))
BASELINE_STRATEGIES = ("grid", "bisection", "cmaes", "random", "response-fit", "secant", "least-squares")
BASELINE_STRATEGIES += ("mujoco-sysid", "rl-ppo", "rl-sac")
BASELINES = Bench(("--strategies", *BASELINE_STRATEGIES))
BASELINES_NOISY = Bench(("--strategies", *BASELINE_STRATEGIES, "--noise", "1e-4"))
CONDITIONS = (
    ("none", ()),
    ("frictionloss 3e-4 N m", ("--env-option", "frictionloss=0.0003")),
    ("frictionloss 1e-3 N m", ("--env-option", "frictionloss=0.001")),
    ("damping 0.01 N m s/rad", ("--env-option", "damping=0.01")),
    ("--noise 1e-4", ("--noise", "1e-4")),
    ("--noise 1e-3", ("--noise", "1e-3")),
)
REALISM_ENVS = ("--envs", "OscId-1dof", "OscId-3dof")
OSCILLATION = ("bisection", "grid", "least-squares")
RESPONSE = ("response-fit", "response-fit-friction", "secant")
#: baselines/README.md: least squares next to the oscillation method (`mujoco-sysid` is left out: an hour or more).
BASELINES_NOISE = ["-m", "benchmarks.baselines_noise", "--envs", "OscId-1dof", "OscId-3dof", "--seeds", "3"]
BASELINES_NOISE += ["--methods", "least-squares-plain", "least-squares-consistent", "bisection"]
#: README.md: `oscid identify` on a published URDF as shipped, the UR5 of example-robot-data (pip; a cmeel
#: package: its files lie under site-packages/cmeel.prefix).
ERD = "example-robot-data"
UR5_URDF = "cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf"
PURELIB = """$(python -c 'import sysconfig; print(sysconfig.get_path("purelib"))')"""
IDENTIFY_UR5 = f'oscid identify "{PURELIB}/{UR5_URDF}" --budget 12 --out ur5.json'


#: docs/realism/*.md: the whole bench.md of four of the oscillation strategies' conditions.
REALISM_FILES = {
    "damping": "__env_option_damping_0_01_",
    "frictionloss-3e-4": "__env_option_frictionloss_0_0003_",
    "frictionloss-1e-3": "__env_option_frictionloss_0_001_",
    "noise-1e-3": "__noise_1e_3_",
}
REALISM_LABELS = {
    "damping": "damping 0.01 N m s/rad",
    "frictionloss-3e-4": "frictionloss 3e-4 N m",
    "frictionloss-1e-3": "frictionloss 1e-3 N m",
    "noise-1e-3": "--noise 1e-3",
}


def _realism(strategies: tuple[str, ...]) -> list[tuple[str, Bench]]:
    return [(label, Bench(("--strategies", *strategies, *REALISM_ENVS, *flags))) for label, flags in CONDITIONS]


def _columns(strategies: tuple[str, ...]) -> list[tuple[str, str]]:
    return [(s, e) for s in strategies for e in ("OscId-1dof", "OscId-3dof")]


def _commands(benches: Sequence[Bench]) -> tuple[str, ...]:
    return tuple(b.command for b in benches)


FIGURES: list[Figure] = [
    Figure(
        "identify-ur5",
        "README.md",
        "cheap",
        (IDENTIFY_UR5,),
        printed(
            IDENTIFY_UR5,
            files=[("ur5.png", "docs/identify_ur5.png")],
            image=(
                "oscid identify on the UR5 URDF: the factors each experiment ran at, the estimate and its std",
                "docs/identify_ur5.png",
            ),
        ),
        needs=(ERD,),
    ),
    Figure(
        "response-fit-noiseless",
        "docs/results.md",
        "cheap",
        _commands([RESPONSE_NOISELESS]),
        bench_tables(RESPONSE_NOISELESS),
    ),
    Figure("bench-default", "docs/results.md", "slow", _commands([DEFAULT]), bench_tables(DEFAULT)),
    Figure("bench-arms", "docs/arms.md", "slow", _commands([ARMS]), bench_tables(ARMS)),
    Figure("bench-arms-ur5e-bodies", "docs/arms.md", "slow", _commands([ARMS]), per_factor(ARMS, "OscId-ur5e", "UR5e")),
    Figure(
        "bench-arms-iiwa-bodies", "docs/arms.md", "slow", _commands([ARMS]), per_factor(ARMS, "OscId-iiwa14", "iiwa 14")
    ),
    Figure(
        "arm-third-party",
        "docs/arms.md",
        "slow",
        ("python benchmarks/arm_third_party.py",),
        script_table(["benchmarks/arm_third_party.py"]),
        needs=("robosuite",),
    ),
    Figure(
        "arm-urdf",
        "docs/arms.md",
        "slow",
        ("python benchmarks/arm_urdf.py",),
        script_table(["benchmarks/arm_urdf.py"]),
        needs=(ERD, "openarm-mujoco"),
    ),
    Figure("bench-arms-md", "docs/bench_arms.md", "slow", _commands([ARMS]), bench_markdown(ARMS)),
    Figure("bench-long", "docs/speed.md", "slow", _commands([LONG]), bench_tables(LONG)),
    Figure("bench-long-md", "docs/bench_long.md", "slow", _commands([LONG]), bench_markdown(LONG)),
    Figure(
        "friction-boundary",
        "docs/realism.md",
        "slow",
        ("python benchmarks/friction_boundary.py",),
        script_table(["benchmarks/friction_boundary.py"]),
    ),
    Figure(
        "realism-oscillation",
        "docs/realism.md",
        "slow",
        _commands([b for _, b in _realism(OSCILLATION)]),
        condition_table(_realism(OSCILLATION), _columns(OSCILLATION)),
    ),
    Figure(
        "realism-response",
        "docs/realism.md",
        "slow",
        _commands([b for _, b in _realism(RESPONSE)]),
        condition_table(_realism(RESPONSE), _columns(RESPONSE), falls=True),
    ),
    *(
        Figure(f"realism-md-{slug}", f"docs/realism/{file}.md", "slow", _commands([bench]), bench_markdown(bench))
        for (label, bench) in _realism(OSCILLATION)
        for slug, file in REALISM_FILES.items()
        if label == REALISM_LABELS[slug]
    ),
    Figure(
        "baselines-noise",
        "baselines/README.md",
        "slow",
        (" ".join(["python", *BASELINES_NOISE]),),
        script_table(BASELINES_NOISE),
    ),
    Figure(
        "baselines",
        "docs/baselines.md",
        "long",
        _commands([BASELINES, BASELINES_NOISY]),
        lambda r: (
            bench_tables(BASELINES, prefix="noiseless: ")(r)
            + "\n"
            + bench_tables(BASELINES_NOISY, prefix="--noise 1e-4: ")(r)
        ),
    ),
]


def block(figure: Figure, body: str) -> str:
    """The text between the markers: the commands that printed it, then the figure."""
    ran = "; ".join(f"`{c}`" for c in figure.commands)
    cost = figure.cost + (f"; needs {', '.join(figure.needs)} installed" if figure.needs else "")
    return (
        f"<!-- figures:{figure.name} -->\n"
        f"*Printed by `python scripts/figures.py --only {figure.name}` ({cost}), which runs {ran}.*\n\n"
        f"{body.rstrip()}\n"
        f"<!-- /figures:{figure.name} -->"
    )


def marker_span(text: str, name: str) -> tuple[int, int]:
    """Where the block of `name` (markers included) lies in `text`."""
    start = text.find(f"<!-- figures:{name} -->")
    end_marker = f"<!-- /figures:{name} -->"
    end = text.find(end_marker, start)
    if start < 0 or end < 0:
        raise SystemExit(f"figures: no <!-- figures:{name} --> ... <!-- /figures:{name} --> markers")
    return start, end + len(end_marker)


#: Numbers below these are round-off (their digits are the CPU's, not the method's): compared as bounds.
ROUNDOFF = 1e-10
CORIOLIS_ROUNDOFF = 1e-6
_NUMBER = re.compile(r"(?<![\w.])[-+]?[0-9]+(?:\.[0-9]+)?e[-+]?[0-9]+(?![\w.])")


def mask_roundoff(text: str) -> str:
    """Numbers in tables below round-off level as the bound they are below ("<1e-10"); in a column whose header
    names Coriolis the bound is `CORIOLIS_ROUNDOFF` (those factors are weakly identified: round-off grows by
    the fit's conditioning), elsewhere `ROUNDOFF`."""

    def bound(floor: float) -> Callable[[re.Match[str]], str]:
        def sub(m: re.Match[str]) -> str:
            return f"<{floor:.0e}" if abs(float(m.group(0))) < floor else m.group(0)

        return sub

    out, floors, fenced = [], [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif fenced:  # a printed text block (a command's output)
            line = _NUMBER.sub(bound(ROUNDOFF), line)
        elif line.startswith("|"):
            cells = line.split("|")
            if not floors and "---" not in line:
                floors = [CORIOLIS_ROUNDOFF if "coriolis" in c.lower() else ROUNDOFF for c in cells]
            elif "---" not in line:
                cells = [_NUMBER.sub(bound(floors[i] if i < len(floors) else ROUNDOFF), c) for i, c in enumerate(cells)]
            line = "|".join(cells)
        else:
            floors = []
        out.append(line)
    return "\n".join(out)


def comparable(text: str) -> str:
    """What `--check` compares: the text with wall-clock cells and round-off numbers masked."""
    return mask_roundoff(mask_wall(text))


def check_markers(figures: Sequence[Figure]) -> list[str]:
    """The problems of the figures' markers (each start and end marker once in its file, the start first): one
    line each, found before anything runs."""
    problems = []
    for f in figures:
        path = ROOT / f.path
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            problems.append(f"{f.name}: cannot read {f.path}: {exc.strerror or exc}")
            continue
        start, end = f"<!-- figures:{f.name} -->", f"<!-- /figures:{f.name} -->"
        counts = text.count(start), text.count(end)
        if counts != (1, 1):
            problems.append(
                f"{f.name}: {f.path} has {counts[0]} {start} and {counts[1]} {end} markers; it needs one of each "
                "(remove a duplicated block, restore a missing marker)"
            )
        elif text.find(end) < text.find(start):
            problems.append(f"{f.name}: {f.path} has {end} before {start}; put the block between them in order")
    return problems


def mask_wall(text: str) -> str:
    """Blank the cells of every table column whose header says 'wall s' (wall time is not reproducible)."""
    out, columns = [], []
    for line in text.splitlines():
        if line.startswith("|"):
            cells = line.split("|")
            if not columns and "---" not in line:
                columns = [i for i, c in enumerate(cells) if "wall s" in c]
            elif "---" not in line:
                for i in columns:
                    if i < len(cells):
                        cells[i] = " * "
            line = "|".join(cells)
        else:
            columns = []
        out.append(line)
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", action="append", metavar="NAME", help="this figure only (repeatable)")
    parser.add_argument("--cost", choices=("cheap", "slow", "long"), action="append", help="figures of this cost")
    parser.add_argument("--check", action="store_true", help="rerun and compare; write nothing; exit 1 on a change")
    parser.add_argument("--cache", type=Path, help="folder for the benchmark runs (resumed; default: a fresh one)")
    parser.add_argument("--list", action="store_true", help="list the figures and exit")
    args = parser.parse_args(argv)
    known = {f.name: f for f in FIGURES}
    unknown = sorted(set(args.only or []) - set(known))
    if unknown:
        parser.error(f"unknown figure(s) {unknown}; choose from {sorted(known)}")
    chosen = [f for f in FIGURES if (not args.only or f.name in args.only) and (not args.cost or f.cost in args.cost)]
    if args.list:
        for f in chosen:
            needs = f" (needs {', '.join(f.needs)})" if f.needs else ""
            print(f"{f.name:24} {f.cost:6} {f.path}{needs}: {'; '.join(f.commands)}")
        return 0
    problems = check_markers(chosen)
    if problems:
        for line in problems:
            print(f"figures: error: {line}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="figures-") as tmp:
        runner = Runner(args.cache or Path(tmp), write_figures=not args.check)
        changed, skipped = [], []
        for f in chosen:
            why = missing(f)
            if why is not None:
                print(why, file=sys.stderr)
                skipped.append(f.name)
                continue
            start = time.perf_counter()
            new = block(f, f.render(runner))
            path = ROOT / f.path
            text = path.read_text(encoding="utf-8")
            i, j = marker_span(text, f.name)
            old = text[i:j]
            print(f"figures: {f.name}: {time.perf_counter() - start:.0f} s", file=sys.stderr)
            if comparable(old) != comparable(new):
                changed.append(f.name)
                if args.check:  # the masked texts: a row whose only difference is masked is not shown as changed
                    a, b = comparable(old).splitlines(), comparable(new).splitlines()
                    print("\n".join(difflib.unified_diff(a, b, f.path, "regenerated", lineterm="")))
            if not args.check and old != new:
                atomic_write(path, lambda fh, whole=text[:i] + new + text[j:]: fh.write(whole))
    done = len(chosen) - len(skipped)
    print(
        f"figures: {done} regenerated, changed: {', '.join(changed) or 'none'}"
        + (f"; skipped (a package not installed): {', '.join(skipped)}" if skipped else ""),
        file=sys.stderr,
    )
    return 1 if args.check and changed else 0


if __name__ == "__main__":
    raise SystemExit(main())
