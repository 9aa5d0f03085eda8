"""The benchmark command: determinism across runs and backends, kill and resume, bad flags, the claims.

The small configuration shortens the experiments (`steps`) because these
tests are about the benchmark's bookkeeping, not the physics; the claim
"CMA-ES and grid beat random search" runs on the real 5000-step envs.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from search.bench import main, sidecar_paths

ROOT = Path(__file__).resolve().parent.parent
SMALL = [
    "--strategies",
    "grid,bisection,cmaes,random",
    "--envs",
    "OscId-1dof,OscId-2dof",
    "--seeds",
    "2",
    "--budget",
    "8",
    "--env-option",
    "steps=2000",
    "--no-plots",
    "--quiet",
]
N_SMALL = 4 * 2 * 2


def read_rows(path: Path, *, drop_wall: bool = True) -> list[dict[str, str]]:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    if drop_wall:
        for r in rows:
            r.pop("wall_s")
    return rows


def keys(rows: list[dict[str, str]]) -> list[tuple[str, ...]]:
    return [(r["strategy"], r["env"], r["seed"], r["budget"], r["env_options"]) for r in rows]


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small benchmark run once with local processes."""
    out = tmp_path_factory.mktemp("ref") / "bench.csv"
    assert main([*SMALL, "--workers", "2", "--out", str(out)]) == 0
    return out


# -- results files ----------------------------------------------------------------------------


def test_results_file_has_the_promised_columns(reference: Path) -> None:
    rows = read_rows(reference, drop_wall=False)
    assert len(rows) == N_SMALL
    assert len(set(keys(rows))) == N_SMALL
    for col in ("strategy", "env", "seed", "budget", "experiments", "falls", "max_gravity_error", "wall_s"):
        assert col in rows[0]
    for col in (
        "f_g1",
        "f_g2",
        "f_c2",
        "err_f_g1",
        "err_f_g2",
        "err_f_c2",
        "experiments_to_1e-2",
        "experiments_to_1e-3",
    ):
        assert col in rows[0]
    for r in rows:
        assert 1 <= int(r["experiments"]) <= 8
        assert json.loads(r["env_options"]) == {"steps": 2000}
        f = float(r["f_g1"])
        assert float(r["err_f_g1"]) == abs(f - 1.0)
        if r["env"] == "OscId-1dof":
            assert r["f_g2"] == "" and r["max_coriolis_error"] == ""
    traces = [json.loads(line) for line in sidecar_paths(reference)["traces"].read_text().splitlines()]
    assert [tuple(t["key"]) for t in traces] == keys(rows)
    for t, r in zip(traces, rows, strict=True):
        assert len(t["trace"]) == int(r["experiments"])
    md = sidecar_paths(reference)["md"].read_text()
    assert "### OscId-1dof" in md and "### OscId-2dof" in md and "| bisection |" in md


def test_same_seeds_same_file_in_process(reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "bench.csv"
    assert main([*SMALL, "--workers", "1", "--out", str(out)]) == 0
    assert read_rows(out) == read_rows(reference)
    assert sidecar_paths(out)["traces"].read_text() == sidecar_paths(reference)["traces"].read_text()


# slow: starts a local Ray cluster (7-12 s); the ray backend's bounded start is tested by default in test_bad_inputs
@pytest.mark.slow
def test_same_seeds_same_file_with_ray(reference: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    out = tmp_path / "bench.csv"
    assert main([*SMALL, "--backend", "ray", "--workers", "2", "--out", str(out)]) == 0
    assert read_rows(out) == read_rows(reference)
    assert sidecar_paths(out)["traces"].read_text() == sidecar_paths(reference)["traces"].read_text()


def _start_small_benchmark(out: Path, **popen: Any) -> subprocess.Popen:
    """The small benchmark in its own process group (two workers), once it has written two runs."""
    args = [sys.executable, "-m", "search.bench", *SMALL, "--workers", "2", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen(args, cwd=ROOT, env=env, start_new_session=True, **popen)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if out.exists() and out.read_text().count("\n") >= 3:  # header and two runs
            break
        time.sleep(0.02)
    return proc


# slow: kills a running benchmark process and reruns it (about 7 s); resuming is tested by default in
# test_rerun_skips_finished_runs_and_mends_a_torn_line.
@pytest.mark.slow
def test_killed_benchmark_resumes_without_repeating_or_losing_runs(reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "bench.csv"
    proc = _start_small_benchmark(out, stderr=subprocess.DEVNULL)
    try:
        assert proc.poll() is None, "the benchmark finished before it could be killed"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the benchmark and its worker processes
        proc.wait()
    rows = read_rows(out, drop_wall=False)
    before = dict(zip(keys(rows), rows, strict=True))
    assert 2 <= len(before) < N_SMALL

    assert main([*SMALL, "--workers", "2", "--out", str(out)]) == 0
    after = read_rows(out, drop_wall=False)
    assert len(after) == N_SMALL and len(set(keys(after))) == N_SMALL
    for k, r in zip(keys(after), after, strict=True):
        if k in before:
            assert r == before[k]  # same wall time: the run was not repeated
    for r in after:
        r.pop("wall_s")
    assert after == read_rows(reference)
    assert sidecar_paths(out)["traces"].read_text() == sidecar_paths(reference)["traces"].read_text()


def test_rerun_skips_finished_runs_and_mends_a_torn_line(tmp_path: Path) -> None:
    out = tmp_path / "bench.csv"
    one = ["--strategies", "bisection", "--envs", "OscId-1dof", "--seeds", "1", "--budget", "5"]
    opts = ["--env-option", "steps=600", "--no-plots", "--quiet", "--out", str(out)]
    assert main([*one, *opts]) == 0
    first = read_rows(out, drop_wall=False)
    with out.open("a") as fh:
        fh.write("grid,OscId-1dof,0,5,{")  # a run killed mid-write
    # Adding a 2-DOF env widens the header; the finished 1-DOF run is kept as it was.
    both = ["--strategies", "bisection", "--envs", "OscId-1dof,OscId-2dof", "--seeds", "1", "--budget", "5"]
    assert main([*both, *opts]) == 0
    rows = read_rows(out, drop_wall=False)
    assert [r["env"] for r in rows] == ["OscId-1dof", "OscId-2dof"]
    assert rows[0]["wall_s"] == first[0]["wall_s"] and "f_g2" in rows[0]
    assert not out.read_text().count("grid,")


def test_plots_and_table_are_written(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sub" / "b.csv"
    argv = ["--strategies", "random,grid", "--envs", "OscId-2dof", "--seeds", "2", "--budget", "6"]
    assert main([*argv, "--env-option", "steps=600", "--out", str(out)]) == 0
    paths = sidecar_paths(out)
    for name in ("md", "error_png", "ecdf_png", "traces"):
        assert paths[name].exists() and paths[name].stat().st_size > 0
    printed = capsys.readouterr().out
    assert "| random | 2 |" in printed and "| grid | 2 |" in printed
    md = paths["md"].read_text()
    assert "![error versus experiments](b_error.png)" in md and "(ECDF)](b_ecdf.png)" in md  # links both figures


def test_every_strategy_is_drawn_in_its_own_style() -> None:
    """Curves that coincide (response-fit and least-squares meet the targets at once) stay apart: no two of the
    strategies, the baselines included, share colour, line style and marker, and later ones are drawn thinner."""
    from search.bench.report import strategy_styles
    from search.registry import names

    styles = strategy_styles(names())
    looks = {(st["color"], st["ls"], st["marker"]) for st in styles.values()}
    assert len(looks) == len(styles)
    pairs = [(st["ls"], st["marker"]) for st in styles.values()]
    assert len(set(pairs[:7])) == 7  # the default strategies differ even in black and white
    widths = [st["lw"] for st in styles.values()]
    assert widths == sorted(widths, reverse=True) and widths[0] > widths[-1]


def test_a_trace_of_one_point_is_drawn_with_a_marker(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """least-squares spends two experiments: its trace is a point, which a bare line would not show."""
    import matplotlib.axes

    drawn: list[tuple[int, dict]] = []
    real = matplotlib.axes.Axes.plot

    def spy(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        drawn.append((len(args[0]), kwargs))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", spy)
    import matplotlib.figure

    legends: list[str] = []
    monkeypatch.setattr(matplotlib.axes.Axes, "legend", lambda self, *a, **k: legends.append("inside a panel"))
    real_legend = matplotlib.figure.Figure.legend

    def figure_legend(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        legends.append(f"below the panels, headed {kwargs.get('title', '')[:5]!r}")
        return real_legend(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "legend", figure_legend)
    out = tmp_path / "b.csv"
    assert (
        main(
            [
                "--strategies",
                "random",
                "--envs",
                "OscId-1dof",
                "--seeds",
                "1",
                "--budget",
                "1",
                "--quiet",
                "--env-option",
                "steps=300",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    single = [kw for n, kw in drawn if n == 1]
    assert single and all(kw.get("marker") for kw in single), drawn
    assert legends == ["below the panels, headed 'line:'", "below the panels, headed 'Each '"]  # outside the data


# -- bad flags --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--strategies", "grid,nope"], "nope"),
        (["--envs", "OscId-9dof"], "OscId-9dof"),
        (["--envs", "OscIdSearch-1dof"], "OscIdSearch-1dof"),
        (["--budget", "0"], "0"),
        (["--budget", "-3"], "-3"),
        (["--budget", "many"], "many"),
        (["--seeds", "0"], "0"),
        (["--workers", "0"], "0"),
        (["--backend", "slurm"], "slurm"),
        (["--env-option", "colour=3"], "colour"),
        (["--env-option", "steps"], "steps"),
        (["--frobnicate"], "frobnicate"),
    ],
)
def test_bad_flags_give_one_line_and_exit_code_2(
    argv: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main([*argv, "--out", str(tmp_path / "b.csv"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("oscid bench: error:") and needle in err[0], err


def test_unwritable_out_gives_one_line_and_exit_code_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    for out in (blocker / "bench.csv", tmp_path):
        code = main(["--out", str(out), "--quiet", "--budget", "1"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2
        assert len(err) == 1 and err[0].startswith("oscid bench: error:") and str(out) in err[0], err
    assert not list(tmp_path.glob("*.csv"))


def test_module_entry_point_exit_code(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "search.bench", "--budget", "0", "--out", str(tmp_path / "b.csv")],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    expected = "oscid bench: error: --budget must be in [1, 100000] experiments, got 0"
    assert proc.stderr.strip().splitlines() == [expected]


# -- the claim on the real envs ------------------------------------------------------------------


@pytest.mark.slow  # 30-125 s: the benchmark's claim on the real envs
def test_cmaes_and_grid_beat_random_on_every_env(tmp_path: Path) -> None:
    out = tmp_path / "bench.csv"
    argv = ["--strategies", "grid,cmaes,random", "--seeds", "3", "--budget", "100", "--workers", "2"]
    assert main([*argv, "--no-plots", "--quiet", "--out", str(out)]) == 0
    rows = read_rows(out)
    assert len(rows) == 3 * 3 * 3
    for env in ("OscId-1dof", "OscId-2dof", "OscId-3dof"):
        med = {
            s: np.median([float(r["max_gravity_error"]) for r in rows if r["env"] == env and r["strategy"] == s])
            for s in ("grid", "cmaes", "random")
        }
        assert med["cmaes"] < med["random"] and med["grid"] < med["random"], (env, med)


def test_noise_level_reaches_the_experiments(tmp_path) -> None:
    """--noise L runs the same strategies on noisy experiments, recorded in env_options."""
    from search.bench import main as bench

    out = tmp_path / "noisy.csv"
    args = ["--envs", "OscId-1dof", "--strategies", "random", "--seeds", "1", "--budget", "3", "--quiet", "--no-plots"]
    assert bench([*args, "--noise", "1e-4", "--out", str(out), "--env-option", "steps=300"]) == 0
    (row,) = list(csv.DictReader(out.open()))
    options = json.loads(row["env_options"])
    assert options == {"angle_noise": 1e-4, "rate_noise": 1e-3, "steps": 300, "torque_noise": 1e-2}


def test_a_failing_strategy_is_recorded_not_fatal(tmp_path, capsys) -> None:
    """A strategy that raises becomes a row with its error; the other runs finish."""
    import csv

    from search.base import Strategy
    from search.bench import main as bench
    from search.registry import STRATEGIES, register

    if "always-fails" not in STRATEGIES:

        @register("always-fails")
        class AlwaysFails(Strategy):
            def _propose(self):
                raise RuntimeError("solver said no")

    out = tmp_path / "f.csv"
    argv = ["--envs", "OscId-1dof", "--strategies", "random", "always-fails", "--seeds", "2", "--budget", "2"]
    assert bench([*argv, "--workers", "1", "--out", str(out), "--env-option", "steps=200", "--no-plots"]) == 0
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 4
    failed = [r for r in rows if r["strategy"] == "always-fails"]
    assert [r["error"] for r in failed] == ["RuntimeError: solver said no"] * 2
    assert all(r["max_gravity_error"] == "inf" for r in failed)
    assert all(r["error"] == "" and float(r["max_gravity_error"]) < 1 for r in rows if r["strategy"] == "random")
    captured = capsys.readouterr()
    assert "2 (2 failed)" in captured.out and captured.err.count("run failed: always-fails") == 2


def test_an_estimate_answer_is_not_reported_as_fallen() -> None:
    """response-fit answers with an estimate no experiment ran at (value NaN): best_fell is 0, not 1."""
    import math

    from search.bench.record import RunSpec
    from search.bench.run import run_one

    record, _ = run_one(RunSpec("response-fit", "OscId-1dof", 0, 10))
    assert math.isnan(record.best_value)
    assert record.falls == 0
    assert record.best_fell is False
    assert record.max_gravity_error < 1e-9


def test_a_failed_run_is_retried_by_a_rerun(tmp_path, capsys) -> None:
    """A failed run is never "done": the rerun runs it again, replaces its row and says how many it retried."""
    from search.base import Strategy
    from search.bench import main as bench
    from search.registry import STRATEGIES, register

    if "fails-while-told" not in STRATEGIES:

        @register("fails-while-told")
        class FailsWhileTold(Strategy):
            fail = True

            def _propose(self):
                if type(self).fail:
                    raise RuntimeError("not yet")
                return (self.low + self.high) / 2

    cls = STRATEGIES["fails-while-told"]
    out = tmp_path / "r.csv"
    argv = ["--envs", "OscId-1dof", "--strategies", "random,fails-while-told", "--seeds", "1", "--budget", "2"]
    argv += ["--workers", "1", "--out", str(out), "--env-option", "steps=200", "--no-plots"]
    cls.fail = True
    try:
        assert bench(argv) == 0
        first = {r["strategy"]: r for r in csv.DictReader(out.open())}
        assert first["fails-while-told"]["error"] == "RuntimeError: not yet"
        assert "2 runs, 0 already done, 0 retried after failing" in capsys.readouterr().out
        cls.fail = False
        assert bench(argv) == 0
    finally:
        cls.fail = True
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 2  # the failed row was replaced, not kept beside the new one
    second = {r["strategy"]: r for r in rows}
    assert second["fails-while-told"]["error"] == "" and float(second["fails-while-told"]["max_gravity_error"]) < 1
    assert second["random"] == first["random"]  # the finished run was not rerun
    assert "2 runs, 1 already done, 1 retried after failing" in capsys.readouterr().out


def test_a_strategy_whose_extra_is_missing_is_refused_before_anything_runs(tmp_path, monkeypatch, capsys) -> None:
    """One line naming the pip extra, exit code 2, nothing written (the extra's module looked up, not imported)."""
    from search import registry
    from search.bench import main as bench

    monkeypatch.setitem(registry.EXTRA_MODULES, "ls", ("no_such_module_for_the_test",))
    out = tmp_path / "x.csv"
    argv = ["--envs", "OscId-1dof", "--strategies", "random,least-squares", "--seeds", "1", "--budget", "2"]
    assert bench([*argv, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert lines == [
        "oscid bench: error: strategy 'least-squares' needs the extra 'ls': pip install 'oscid[ls]' "
        "(missing: no_such_module_for_the_test)"
    ]
    assert captured.out == "" and list(tmp_path.iterdir()) == []
    monkeypatch.delitem(registry._loaded, "least-squares", raising=False)
    with pytest.raises(ImportError, match=r"needs the extra 'ls': pip install 'oscid\[ls\]'"):
        registry.load("least-squares")  # a library user gets the same line


# slow: starts a benchmark process with two workers and interrupts it (about 10 s); the Ctrl-C handling itself
# is tested by default in test_bad_inputs (test_ctrl_c_saves_the_finished_runs_and_reports_them_in_one_line).
@pytest.mark.slow
def test_ctrl_c_on_the_process_group_is_one_line_and_exit_130(tmp_path: Path) -> None:
    """SIGINT reaches the driver and its worker processes: no traceback from any of them, the reports written."""
    out = tmp_path / "bench.csv"
    proc = _start_small_benchmark(out, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.poll() is None, "the benchmark finished before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130
    saved = len(read_rows(out))
    assert stderr.strip().splitlines() == [f"oscid bench: interrupted: {saved} runs saved; rerun to resume"]
    assert stdout == "" and sidecar_paths(out)["md"].exists()
    assert main([*SMALL, "--workers", "2", "--out", str(out)]) == 0
    assert len(read_rows(out)) == N_SMALL


# slow: starts a local Ray cluster (7-12 s)
@pytest.mark.slow
def test_ray_workers_are_capped_at_the_cpus_ray_sees_and_quiet_silences_ray(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("ray")
    out = tmp_path / "bench.csv"
    tiny = ["--strategies", "random", "--envs", "OscId-1dof", "--seeds", "3", "--budget", "2", "--no-plots"]
    assert main([*tiny, "--backend", "ray", "--workers", "1024", "--quiet", "--out", str(out)]) == 0
    captured = capfd.readouterr()
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert captured.err.strip().splitlines() == [f"oscid bench: --workers 1024 capped at the {cpus} CPUs Ray sees"]
    assert captured.out == "" and len(read_rows(out)) == 3
