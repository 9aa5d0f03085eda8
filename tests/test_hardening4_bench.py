"""Issue 28 (hardening, fourth round): results files, resume, searcher files, figures, the vector env's seeds.

Each test names its item. The benchmarks here are tiny (300-step experiments, budgets of 2): they test the
bookkeeping, not the physics.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import stat
from pathlib import Path

import numpy as np
import pytest
from conftest import figures_module, two_link_arm

from search.bench import main, sidecar_paths


def arm_xml(a: str = "upper", b: str = "lower", mass: float = 2.0) -> str:
    """The README's two-link arm with body names given by the test."""
    return two_link_arm(a, b, mass)


def arm_bench(model: str, out: Path, *extra: str) -> int:
    """One random run of budget 2 on OscId-arm with `model` (a path, as the command line gives it)."""
    flags = ["--envs", "OscId-arm", "--env-option", f"model={model}", "--env-option", "steps=300"]
    flags += ["--strategies", "random", "--seeds", "1", "--budget", "2", "--out", str(out), "--no-plots", "--quiet"]
    return main([*flags, *extra])


CHAIN = ["--strategies", "random", "--envs", "OscId-3dof", "--seeds", "1", "--budget", "2"]
CHAIN += ["--env-option", "steps=300", "--no-plots", "--quiet"]


def one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def read(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        return list(reader.fieldnames or []), list(reader)


@pytest.fixture(scope="module")
def chain_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished 3-DOF results file (has the Coriolis columns f_c2, f_c3)."""
    out = tmp_path_factory.mktemp("chain") / "bench.csv"
    assert main([*CHAIN, "--out", str(out)]) == 0
    return out


def test_item2_body_named_like_a_results_column_is_refused(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    """Item 2: an arm whose bodies are named `seed` and `error` is refused, naming the body and the rename; before,
    the header had `seed` and `error` twice and the rerun refused its own file."""
    out = tmp_path / "bench.csv"
    for a, b, shown in [("seed", "error", "'seed'"), ("upper", "err_x", "'err_x'"), ("f_g1", "lower", "'f_g1'")]:
        model = tmp_path / "arm.xml"
        model.write_text(arm_xml(a, b))
        assert arm_bench(str(model), out) == 2
        line = one_error_line(capsys)
        assert f"body {shown}" in line and "rename the body" in line, line
        assert not out.exists() and not sidecar_paths(out)["lock"].exists()


def test_item2_ordinary_body_names_keep_their_columns(tmp_path: Path) -> None:
    """Item 2: the other body names keep their columns as before (no prefix), and a rerun reads its own file."""
    model = tmp_path / "arm.xml"
    model.write_text(arm_xml("upper", "lower"))
    out = tmp_path / "bench.csv"
    assert arm_bench(str(model), out) == 0
    header, rows = read(out)
    assert {"upper", "lower", "err_upper", "err_lower"} <= set(header) and len(header) == len(set(header))
    assert rows[0]["seed"] == "0" and rows[0]["error"] == ""
    assert arm_bench(str(model), out) == 0


def test_item3_resume_keys_on_the_model_content_not_its_path(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    """Item 3: the same `model=arm.xml` from two folders holding different arms, and the same file edited in place,
    each run again (before: "1 already done", the first arm's result kept); the same bytes elsewhere do not."""
    out = tmp_path / "bench.csv"
    one, two, same = tmp_path / "one", tmp_path / "two", tmp_path / "same"
    for folder, mass in ((one, 2.0), (two, 2.5), (same, 2.0)):
        folder.mkdir()
        (folder / "arm.xml").write_text(arm_xml(mass=mass))
    monkeypatch.chdir(one)
    assert arm_bench("arm.xml", out) == 0
    monkeypatch.chdir(two)
    assert arm_bench("arm.xml", out) == 0
    _, rows = read(out)
    assert len(rows) == 2 and len({r["env_options"] for r in rows}) == 2
    digests = [json.loads(r["env_options"])["inputs_sha256"] for r in rows]
    assert all(len(d) == 64 for d in digests) and digests[0] != digests[1]
    monkeypatch.chdir(same)  # the first arm's bytes in another folder: the same model, already done
    assert arm_bench("arm.xml", out) == 0
    assert len(read(out)[1]) == 2
    (same / "arm.xml").write_text(arm_xml(mass=3.0))  # edited in place
    assert arm_bench("arm.xml", out) == 0
    assert len(read(out)[1]) == 3


def test_item3_an_included_file_or_mesh_is_part_of_the_model(tmp_path: Path) -> None:
    """Item 3: the digest covers the files the model includes and the assets it loads, not their folder."""
    from search.bench.inputs import inputs_digest

    folder = tmp_path / "a"
    (folder / "sub").mkdir(parents=True)
    (folder / "meshes").mkdir()
    (folder / "meshes" / "m.obj").write_text(
        "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"
    )
    (folder / "sub" / "lower.xml").write_text(
        '<mujoco><body name="lower" pos="0 0 -0.4"><joint name="elbow" axis="0 1 0"/>'
        '<inertial pos="0 0 -0.15" mass="1" diaginertia="0.01 0.01 0.001"/><geom type="mesh" mesh="m"/></body></mujoco>'
    )
    (folder / "arm.xml").write_text(
        '<mujoco><compiler meshdir="meshes"/><asset><mesh name="m" file="m.obj"/></asset><worldbody>'
        '<body name="base" pos="0 0 1"><body name="upper"><joint name="shoulder" axis="0 1 0"/>'
        '<inertial pos="0 0 -0.2" mass="2" diaginertia="0.03 0.03 0.002"/><include file="sub/lower.xml"/>'
        "</body></body></worldbody></mujoco>"
    )
    first = inputs_digest({"model": str(folder / "arm.xml")})
    copy = shutil.copytree(folder, tmp_path / "b")
    assert inputs_digest({"model": str(copy / "arm.xml")}) == first
    (copy / "sub" / "lower.xml").write_text((copy / "sub" / "lower.xml").read_text().replace('mass="1"', 'mass="1.1"'))
    second = inputs_digest({"model": str(copy / "arm.xml")})
    assert second != first
    with (copy / "meshes" / "m.obj").open("a") as fh:
        fh.write("v 0 0 0.2\n")
    assert inputs_digest({"model": str(copy / "arm.xml")}) not in (first, second)
    assert inputs_digest({}) == inputs_digest({"arm": "ur5e"}) == inputs_digest({"model": arm_xml()}) == ""
    # A nested include, which MuJoCo 4 resolves from the including file's folder: edited, another model.
    lower = (copy / "sub" / "lower.xml").read_text()
    (copy / "sub" / "lower.xml").write_text('<mujoco><include file="deeper.xml"/></mujoco>')
    (copy / "sub" / "deeper.xml").write_text(lower)
    nested = inputs_digest({"model": str(copy / "arm.xml")})
    (copy / "sub" / "deeper.xml").write_text(lower.replace('mass="1.1"', 'mass="1.2"'))
    assert inputs_digest({"model": str(copy / "arm.xml")}) != nested


def test_item3_chain_cells_are_unchanged(chain_csv: Path) -> None:
    """Item 3: envs that read no file have no digest: the env_options cell is what it was."""
    _, rows = read(chain_csv)
    assert [json.loads(r["env_options"]) for r in rows] == [{"steps": 300}]


def test_item4_a_missing_column_is_refused_untouched(chain_csv: Path, tmp_path: Path, capsys) -> None:  # noqa: ANN001
    """Item 4: deleting only `err_f_c2` (before: the f_c2 answers were rewritten empty, exit 0), or f_c2 with its
    twin, or a fixed column, or duplicating one, is refused in one line and the file is left byte for byte."""
    header, rows = read(chain_csv)
    cases = {
        "err_f_c2": [c for c in header if c != "err_f_c2"],
        "f_c2": [c for c in header if c not in ("f_c2", "err_f_c2")],
        "max_coriolis_error": [c for c in header if c != "max_coriolis_error"],
        "twice": [*header[:-1], "seed", "wall_s"],
    }
    for name, columns in cases.items():
        out = tmp_path / name / "bench.csv"
        out.parent.mkdir()
        with out.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows)
        before = out.read_bytes()
        assert main([*CHAIN, "--out", str(out)]) == 2, name
        line = one_error_line(capsys)
        assert ("lacks the column" in line or "twice" in line) and "left as it is" in line, line
        assert out.read_bytes() == before and sorted(p.name for p in out.parent.iterdir()) == ["bench.csv"]


@pytest.mark.parametrize("cell", ['["steps", 300]', '"steps=300"', "3", '{"steps": 300, "inputs_sha256": 5}'])
def test_item9_env_options_that_are_not_an_object(chain_csv: Path, tmp_path: Path, capsys, cell: str) -> None:  # noqa: ANN001
    """Item 9: a JSON list or string in the env_options cell was a TypeError traceback (exit 1): now one line
    naming the line and the column, the file left as it is."""
    out = tmp_path / "bench.csv"
    header, rows = read(chain_csv)
    rows[0]["env_options"] = cell
    with out.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=header, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    before = out.read_bytes()
    assert main([*CHAIN, "--out", str(out)]) == 2
    line = one_error_line(capsys)
    assert "line 2" in line and "column 'env_options'" in line, line
    assert out.read_bytes() == before


def test_item19_a_resume_keeps_the_permissions(chain_csv: Path, tmp_path: Path) -> None:
    """Item 19: a 600 results file (and its traces) stays 600 after a resume (before: 644)."""
    out = tmp_path / "bench.csv"
    shutil.copy(chain_csv, out)
    traces = sidecar_paths(out)["traces"]
    shutil.copy(sidecar_paths(chain_csv)["traces"], traces)
    os.chmod(out, 0o600)
    os.chmod(traces, 0o640)
    assert main([*CHAIN, "--out", str(out)]) == 0
    assert stat.S_IMODE(out.stat().st_mode) == 0o600 and stat.S_IMODE(traces.stat().st_mode) == 0o640


def test_item22_no_lock_file_after_a_run(chain_csv: Path) -> None:
    """Item 22: `bench.csv.lock` is removed when the run ends (it was left behind)."""
    assert chain_csv.exists() and not sidecar_paths(chain_csv)["lock"].exists()


def test_item22_the_lock_still_excludes_and_survives_a_removal(tmp_path: Path) -> None:
    """Item 22: while one holds the lock a second is refused; a lock taken on a file its holder then removed is
    given up for the new file, so two benchmarks never both hold one."""
    from search.bench.store import BenchError, OutLock

    out = tmp_path / "bench.csv"
    lock = sidecar_paths(out)["lock"]
    with OutLock(out):
        assert lock.exists()
        with pytest.raises(BenchError, match="in use by another oscid bench"), OutLock(out):
            pass
    assert not lock.exists()
    stale = OutLock(out)
    real_open = os.open
    calls: list[int] = []

    def open_then_lose_it(path, flags, mode=0o777):  # noqa: ANN001, ANN202
        fd = real_open(path, flags, mode)
        if not calls:  # the first file opened is removed (its holder finished) before it is locked
            os.unlink(path)
        calls.append(fd)
        return fd

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(os, "open", open_then_lose_it)
        with stale:
            assert len(calls) == 2 and lock.exists() and os.fstat(stale.fd).st_ino == lock.stat().st_ino  # type: ignore[arg-type]
    assert not lock.exists()


def test_item11_vector_reset_takes_numpy_integer_seeds() -> None:
    """Item 11: `make_vec(...).reset(seed=[np.int64(1), np.int64(2)])` passed the project's check and then
    Gymnasium raised; the seeds are taken as the ints they are, the same as `[1, 2]`."""
    import gymnasium as gym

    import osc_env  # noqa: F401

    env = gym.make_vec("OscId-1dof", num_envs=2, steps=300, angle_noise=1e-4)
    obs_a, _ = env.reset(seed=[np.int64(1), np.int64(2)])
    a = env.step(np.full((2, 1), 1.05))
    obs_b, _ = env.reset(seed=[1, 2])
    b = env.step(np.full((2, 1), 1.05))
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(a[1], b[1])
    with pytest.raises(ValueError, match="non-negative integers"):
        env.reset(seed=[np.float64(1.5), 2])
    env.close()


def test_item11_lock_none_locks_nothing(tmp_path: Path) -> None:
    """Item 11: `lock=None` was a TypeError ('NoneType' object is not iterable): it locks no joint, as the default
    does; a lock that is not a name or a list of names is one ValueError line."""
    import gymnasium as gym

    import osc_env  # noqa: F401

    model = tmp_path / "arm.xml"
    model.write_text(arm_xml())
    env = gym.make("OscId-arm", model=str(model), lock=None, steps=300).unwrapped
    assert env.factor_names == gym.make("OscId-arm", model=str(model), steps=300).unwrapped.factor_names
    with pytest.raises(ValueError, match="lock must be a joint name or a list of joint names"):
        gym.make("OscId-arm", model=str(model), lock=3, steps=300)


def _searcher_file(path: Path, meta: object, weights: list[np.ndarray] | None = None) -> Path:
    from baselines.searcher import shipped_path

    with np.load(shipped_path("OscIdSearch-1dof"), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != "meta"}
    if weights is not None:
        arrays = {f"w{i}": w for i, w in enumerate(weights)}
    np.savez(path, meta=np.array(json.dumps(meta)), **arrays)
    return path


def test_item10_broken_searcher_files_are_one_line_naming_the_file(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    """Item 10: a truncated .npz (BadZipFile), an empty one (EOFError), meta without quantiles or n_links or a list
    (KeyError, TypeError), a step quantile not among the quantiles ("0.3 is not in list"), an output layer of the
    wrong size ("cannot reshape array of size 128"): one line each from `evaluate`, naming the file."""
    from baselines.learn_to_search import main
    from baselines.searcher import shipped_path

    good = json.loads(str(np.load(shipped_path("OscIdSearch-1dof"))["meta"]))
    with np.load(shipped_path("OscIdSearch-1dof")) as z:
        weights = [z[f"w{i}"] for i in range(len([k for k in z.files if k.startswith("w")]))]
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(shipped_path("OscIdSearch-1dof").read_bytes()[:5000])
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    wide = [*weights[:-2], np.zeros((weights[-2].shape[0], 128), np.float32), np.zeros(128, np.float32)]
    cases = {
        truncated: "truncated",
        empty: "it is empty",
        _searcher_file(tmp_path / "noq.npz", {k: v for k, v in good.items() if k != "quantiles"}): "'quantiles'",
        _searcher_file(tmp_path / "non.npz", {k: v for k, v in good.items() if k != "n_links"}): "'n_links'",
        _searcher_file(tmp_path / "list.npz", [1, 2]): "meta must be a JSON object",
        _searcher_file(tmp_path / "q.npz", {**good, "step_quantile": 0.3}): "step_quantile 0.3 is not one of",
        _searcher_file(tmp_path / "wide.npz", good, wide): "outputs 128 numbers",
        _searcher_file(tmp_path / "nan.npz", good, [np.full_like(w, np.nan) for w in weights]): "not finite",
        _searcher_file(tmp_path / "rule.npz", {**good, "reference": "best"}): "reference 'best' is not one of",
    }
    for path, words in cases.items():
        argv = ["evaluate", "--searcher", str(path), "--eval-robots", "1", "--session-length", "12"]
        assert main([*argv, "--methods", "learned", "--engine", "compiled"]) == 2, path
        line = one_error_line(capsys)
        assert f"not a searcher file: {str(path)!r}" in line and words in line, line
    three = json.loads(str(np.load(shipped_path("OscIdSearch-3dof"))["meta"]))
    with np.load(shipped_path("OscIdSearch-3dof")) as z:
        weights3 = [z[f"w{i}"] for i in range(len([k for k in z.files if k.startswith("w")]))]
    other = _searcher_file(
        tmp_path / "three.npz", {**three, "env_id": "OscIdSearch-1dof", "session_length": 12}, weights3
    )
    argv = ["evaluate", "--searcher", str(other), "--eval-robots", "1", "--session-length", "12"]
    assert main([*argv, "--methods", "learned", "--engine", "compiled"]) == 2
    line = one_error_line(capsys)
    assert f"searcher {str(other)!r} is for 3 links, OscIdSearch-1dof has 1" in line, line


def test_item10_curves_with_a_missing_or_foreign_report(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    """Item 10: `curves --json missing.json` was a FileNotFoundError traceback; a report that is not JSON or not an
    evaluate report is one line naming it too; nothing is written."""
    from baselines.learn_to_search import main

    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "list.json").write_text("[1, 2]")
    out = tmp_path / "c.png"
    for name, words in (
        ("missing.json", "no such file"),
        ("bad.json", "not a JSON report"),
        ("list.json", "needs env"),
    ):
        assert main(["curves", "--out", str(out), "--json", str(tmp_path / name)]) == 2
        line = one_error_line(capsys)
        assert repr(str(tmp_path / name)) in line and words in line, line
    assert not out.exists()


def test_item20_searcher_train_experiments_is_the_runs_budget(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    """Item 20: `--experiments 24 --rounds 8` trained 768 experiments (32 times the budget, the help says "in all
    rounds"): a budget below one robot's sessions per round is refused in one line, nothing written; a budget
    that fits trains what it asks up to whole robots per round."""
    pytest.importorskip("torch")
    from baselines.searcher_train import Settings, main, train

    out = tmp_path / "s.npz"
    assert main(["--experiments", "24", "--rounds", "8", "--out", str(out)]) == 2
    line = one_error_line(capsys)
    assert "--experiments 24" in line and "768" in line, line
    assert not out.exists()
    tiny = Settings(session_length=4, steps=300, experiments=40, rounds=2, sessions_per_robot=2, robots_per_batch=4)
    tiny.epochs, tiny.hidden, tiny.validation_robots = 1, [8], 1
    net = train(tiny, progress=False)
    assert net.meta["train_experiments"] == 48  # 2 rounds of 20, each rounded up to 3 robots of 8


_figures = figures_module


def _page(figures, name: str = "response-fit-noiseless") -> str:  # noqa: ANN001
    """The file, relative to the repository, that holds figure `name`'s markers."""
    return next(f.path for f in figures.FIGURES if f.name == name)


def _write(root: Path, page: str, text: str) -> None:
    (root / page).parent.mkdir(parents=True, exist_ok=True)
    (root / page).write_text(text, encoding="utf-8")


def _block(figures, name: str = "response-fit-noiseless") -> str:  # noqa: ANN001
    text = (figures.ROOT / _page(figures, name)).read_text(encoding="utf-8")
    i, j = figures.marker_span(text, name)
    return text[i:j]


def test_item12_roundoff_digits_compare_as_bounds_and_a_real_change_still_shows() -> None:
    """Item 12: the cheap figure's round-off digits differ between CPUs (2.53e-14 in its page, 1.89e-14 rerun;
    Coriolis 2.5e-9 vs 1.2e-9): `--check` compares them as bounds; an error that really changed still differs,
    and a row whose only difference is its wall-clock cell is not shown as changed."""
    figures = _figures()
    block = _block(figures)
    assert "2.53e-14 [1.3e-14, 2.8e-14]" in block and "| 2.5e-09 |" in block  # the page as shipped
    other_cpu = block.replace("2.53e-14 [1.3e-14, 2.8e-14]", "1.89e-14 [9.1e-15, 3.1e-14]").replace(
        "2.5e-09", "1.2e-09"
    )
    assert figures.comparable(other_cpu) == figures.comparable(block)
    for real in (
        block.replace("2.53e-14 [1.3e-14", "2.53e-04 [1.3e-14"),
        block.replace("2.5e-09", "3.0e-05"),
        block.replace("| 3/3, 2, 2 |", "| 2/3, 2, 2 |", 1),
    ):
        assert figures.comparable(real) != figures.comparable(block)
    wall = re.sub(r"\| [0-9.]+ \|$", "| 9.9 |", block, count=1, flags=re.M)  # the first row's wall s (last) cell
    assert wall != block and figures.comparable(wall) == figures.comparable(block)


@pytest.mark.parametrize("damage", ["duplicated", "no end marker", "end first"])
def test_item12_markers_are_checked_before_anything_runs(tmp_path: Path, monkeypatch, capsys, damage: str) -> None:  # noqa: ANN001
    """Item 12: a duplicated marker block stayed stale with exit 0, and a missing end marker was found only after
    the run (hours for the long figures): every marker is checked first, exit 2, nothing run or written."""
    figures = _figures()
    page = _page(figures)
    text = (figures.ROOT / page).read_text(encoding="utf-8")
    block = _block(figures)
    end = "<!-- /figures:response-fit-noiseless -->"
    damaged = {
        "duplicated": text + "\n" + block + "\n",
        "no end marker": text.replace(end, ""),
        "end first": text.replace(block, block.replace(end, "").replace("<!-- figures:", end + "\n<!-- figures:")),
    }[damage]
    _write(tmp_path, page, damaged)
    monkeypatch.setattr(figures, "ROOT", tmp_path)

    def never(self, bench):  # noqa: ANN001, ANN202
        raise AssertionError("a bench ran before the markers were checked")

    monkeypatch.setattr(figures.Runner, "records", never)
    for argv in (["--check", "--only", "response-fit-noiseless"], ["--only", "response-fit-noiseless"]):
        assert figures.main(argv) == 2
        line = one_error_line(capsys)
        assert "response-fit-noiseless" in line and page in line, line
    assert (tmp_path / page).read_text(encoding="utf-8") == damaged


def test_adversary_figures_never_mix_other_runs_of_a_cache_folder(tmp_path: Path) -> None:
    """Adversary: a `--cache` folder holding runs of other flags (another budget, another strategy) gave them
    to the figure (it kept every row of the strategy); only the runs the bench plans are read."""
    figures = _figures()
    tiny = ("--seeds", "1", "--env-option", "steps=200", "--workers", "1")
    bench = figures.Bench(("--strategies", "random", "--envs", "OscId-1dof", "--budget", "2", *tiny))
    out = tmp_path / figures.cache_folder(bench) / "bench.csv"
    out.parent.mkdir()
    flags = ["--strategies", "random", "--envs", "OscId-1dof", *tiny, "--no-plots", "--quiet", "--out", str(out)]
    assert main([*flags, "--budget", "3"]) == 0
    assert main([*flags, "--budget", "3", "--envs", "OscId-2dof"]) == 0
    records = figures.Runner(tmp_path, write_figures=False).records(bench)
    assert [(r.spec.env, r.spec.budget) for r in records] == [("OscId-1dof", 2)]
    assert len(read(out)[1]) == 3
    other = figures.Bench(("--strategies", "random", "--envs", "OscId-1dof", "--budget", "2", *tiny[:-2]))
    assert figures.cache_folder(other) != figures.cache_folder(bench)


# slow: reruns the cheap figure's benchmark (about 10 s on 2 cores)
@pytest.mark.slow
def test_item12_check_passes_on_another_cpus_readme(tmp_path: Path, monkeypatch, capsys) -> None:  # noqa: ANN001
    """Item 12: `figures.py --check --cost cheap` against a README whose round-off digits are another machine's
    passes (exit 0); with a real change in the 3-DOF row it fails (exit 1), and its diff shows that row only, not
    the 1-DOF row whose wall-clock cell alone differs."""
    figures = _figures()
    page = _page(figures)
    text = (figures.ROOT / page).read_text(encoding="utf-8")
    block = _block(figures)
    other = block.replace("2.53e-14 [1.3e-14, 2.8e-14]", "1.89e-14 [9.1e-15, 3.1e-14]").replace("2.5e-09", "1.2e-09")
    monkeypatch.setattr(figures, "ROOT", tmp_path)
    _write(tmp_path, page, text.replace(block, other))
    assert figures.main(["--check", "--cost", "cheap"]) == 0
    assert "| 2.9e-08 | 3 | 0.9 |" in other and "| - | 3 | 0.7 |" in other
    changed = other.replace("| 2.9e-08 | 3 | 0.9 |", "| 2.9e-08 | 4 | 0.9 |").replace(
        "| - | 3 | 0.7 |", "| - | 3 | 9.9 |"
    )
    _write(tmp_path, page, text.replace(block, changed))
    capsys.readouterr()
    assert figures.main(["--check", "--cost", "cheap"]) == 1
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith(("-|", "+|"))]
    assert len(rows) == 2 and all("| <1e-06 |" in r for r in rows), rows  # the 3-DOF row (its Coriolis cell)


def test_adversary_an_arm_json_file_and_text_assets_are_keyed_by_content(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    """Adversary (item 3's class): `arm=params.json` and MJCF text with `assets=folder` name files too; the same
    path with other bytes is another run, the same bytes elsewhere the same one."""
    from osc_env.arm.build import load_arm_params
    from search.bench.inputs import inputs_digest

    params = load_arm_params("ur5e")
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "a" / "arm.json").write_text(json.dumps(params))
    (tmp_path / "b" / "arm.json").write_text(json.dumps({**params, "name": "other"}))
    a, b = (inputs_digest({"arm": str(tmp_path / x / "arm.json")}) for x in "ab")
    assert a and b and a != b
    shutil.copy(tmp_path / "a" / "arm.json", tmp_path / "b" / "arm.json")
    assert inputs_digest({"arm": str(tmp_path / "b" / "arm.json")}) == a
    text = arm_xml().replace("<worldbody>", '<asset><mesh name="m" file="m.obj"/></asset><worldbody>')
    text = text.replace(
        'mass="1" diaginertia="0.01 0.01 0.001"/>',
        'mass="1" diaginertia="0.01 0.01 0.001"/><geom type="mesh" mesh="m"/>',
    )
    mesh = "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"
    (tmp_path / "a" / "m.obj").write_text(mesh)
    (tmp_path / "b" / "m.obj").write_text(mesh.replace("0.1 0 0", "0.2 0 0"))
    a, b = (inputs_digest({"model": text, "assets": str(tmp_path / x)}) for x in "ab")
    assert a and b and a != b
    # Text that includes a file (MuJoCo reads it from the working folder): the file's bytes count.
    lower = '<body name="lower" pos="0 0 -0.4">'
    start, end = text.index(lower), text.index("</body></body>")
    (tmp_path / "a" / "lower.xml").write_text(f"<mujoco>{text[start:end]}</body></mujoco>")
    including = text[:start] + '<include file="lower.xml"/>' + text[end + len("</body>") :]
    monkeypatch.chdir(tmp_path / "a")
    first = inputs_digest({"model": including})
    lower_xml = (tmp_path / "a" / "lower.xml").read_text()
    (tmp_path / "a" / "lower.xml").write_text(lower_xml.replace('mass="1"', 'mass="1.3"'))
    assert first and inputs_digest({"model": including}) != first


def test_adversary_a_row_from_other_code_is_rerun(chain_csv: Path, tmp_path: Path, capsys) -> None:  # noqa: ANN001
    """Adversary: a finished row under the same key whose search box is not the one this code draws for its seed
    (a row from other code, or edited) was taken as done; it runs again and the summary says so."""
    out = tmp_path / "bench.csv"
    header, rows = read(chain_csv)
    rows[0]["box_low"] = json.dumps([0.5] * len(json.loads(rows[0]["box_low"])))
    rows[0]["experiments"] = "7"
    with out.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=header, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    flags = [f for f in CHAIN if f != "--quiet"]
    assert main([*flags, "--out", str(out)]) == 0
    assert "1 rerun: their box or factors are not this code's" in capsys.readouterr().out
    (again,) = read(out)[1]
    assert again["box_low"] == read(chain_csv)[1][0]["box_low"] and again["experiments"] != "7"
    assert main([*CHAIN, "--out", str(out)]) == 0 and read(out)[1] == [again]
