"""The benchmark's results files: append as runs finish, resume, rewrite in a canonical order, sidecars.

`bench.csv` gets one row per run, appended (and fsynced) as runs finish, so
a killed benchmark loses nothing and a rerun with the same `--out` skips the
finished runs; at the end the CSV and its `.traces.jsonl` are rewritten
atomically in a fixed order, so the same seeds give the same file whatever
the backend (wall time aside).
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from search.bench.record import KEY_COLUMNS, Key, RunRecord


class BenchError(Exception):
    """A bad flag or an unusable output: reported as one line, exit code 2."""


def sidecar_paths(out: Path) -> dict[str, Path]:
    """The files written next to the CSV."""
    stem = out.stem
    return {
        "traces": out.with_name(f"{stem}.traces.jsonl"),
        "md": out.with_name(f"{stem}.md"),
        "error_png": out.with_name(f"{stem}_error.png"),
        "ecdf_png": out.with_name(f"{stem}_ecdf.png"),
    }


def load_records(out: Path) -> tuple[list[str] | None, dict[Key, RunRecord]]:
    """Finished runs in an existing CSV, by key; a torn last line (killed mid-write) is dropped.

    Raises:
        BenchError: the file is not a benchmark results file.
    """
    if not out.exists():
        return None, {}
    try:
        text = out.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise BenchError(f"--out {str(out)!r} exists and is not a benchmark results file (not UTF-8 text)") from exc
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    reader = csv.DictReader(io.StringIO(text))
    header = list(reader.fieldnames or [])
    if header and (header[: len(KEY_COLUMNS)] != list(KEY_COLUMNS) or header[-1] != "wall_s"):
        raise BenchError(f"--out {str(out)!r} exists and is not a benchmark results file (header {header[:5]}...)")
    records: dict[Key, RunRecord] = {}
    for row in reader:
        if any(row.get(c) is None for c in header) or None in row:
            continue
        try:
            record = RunRecord.from_row(row)
        except (ValueError, KeyError):
            continue  # a damaged row: the run counts as not done
        records[record.key] = record
    return header or None, records


def load_traces(path: Path) -> dict[Key, list[float]]:
    """The error traces in a `.traces.jsonl`, by run key; torn lines are skipped."""
    traces: dict[Key, list[float]] = {}
    if not path.exists():
        return traces
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
            key = tuple(str(k) for k in rec["key"])
            if len(key) != len(KEY_COLUMNS):
                continue
            traces[key] = [float(v) for v in rec["trace"]]  # type: ignore[index]
        except (ValueError, KeyError, TypeError):
            continue  # a torn line from a killed run
    return traces


def order(key: Key, env_rank: dict[str, int], strategy_rank: dict[str, int]) -> tuple[Any, ...]:
    """The canonical sort key of a run: env, options, budget, strategy, seed."""
    strategy, env, seed, budget, options = key
    return (
        env_rank.get(env, len(env_rank)),
        env,
        options,
        int(budget),
        strategy_rank.get(strategy, len(strategy_rank)),
        strategy,
        int(seed),
    )


def _row_text(header: Sequence[str], row: dict[str, str]) -> str:
    buf = io.StringIO()
    csv.DictWriter(buf, fieldnames=list(header), restval="", lineterminator="\n").writerow(
        {c: row.get(c, "") for c in header}
    )
    return buf.getvalue()


def write_canonical(
    out: Path,
    header: list[str],
    records: dict[Key, RunRecord],
    traces: dict[Key, list[float]],
    *,
    envs: Sequence[str],
    strategies: Sequence[str],
) -> None:
    """Rewrite the CSV and traces atomically, in a fixed order (envs, options, budget, strategies, seeds)."""
    env_rank = {e: i for i, e in enumerate(envs)}
    strategy_rank = {s: i for i, s in enumerate(strategies)}
    keys = sorted(records, key=lambda k: order(k, env_rank, strategy_rank))
    tmp = out.with_name(out.name + ".tmp")
    with tmp.open("w", newline="") as fh:
        csv.DictWriter(fh, fieldnames=header, lineterminator="\n").writeheader()
        for k in keys:
            fh.write(_row_text(header, records[k].to_row()))
    os.replace(tmp, out)
    tpath = sidecar_paths(out)["traces"]
    ttmp = tpath.with_name(tpath.name + ".tmp")
    with ttmp.open("w") as fh:
        for k in keys:
            if k in traces:
                fh.write(json.dumps({"key": list(k), "trace": traces[k]}) + "\n")
    os.replace(ttmp, tpath)


class ResultsWriter:
    """Appends finished runs: the trace first, then the CSV row, which marks the run done."""

    def __init__(self, out: Path, header: list[str]) -> None:
        self.out, self.header = out, header
        self.traces_path = sidecar_paths(out)["traces"]

    def write(self, record: RunRecord, trace: dict[str, Any]) -> None:
        with self.traces_path.open("a") as fh:
            fh.write(json.dumps(trace) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        with self.out.open("a", newline="") as fh:
            fh.write(_row_text(self.header, record.to_row()))
            fh.flush()
            os.fsync(fh.fileno())


def check_writable(out: Path, default: str) -> None:
    """Refuse a directory, a foreign or corrupted file, or an unwritable place before anything is written."""
    if out.exists() and out.is_dir():
        raise BenchError(f"--out {str(out)!r} is a directory; give a file path such as {default}")
    load_records(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with out.open("a"):
            pass
        with sidecar_paths(out)["traces"].open("a"):
            pass
    except OSError as exc:
        raise BenchError(f"--out {str(out)!r} is not writable: {exc.strerror or exc}") from exc
