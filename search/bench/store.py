"""The benchmark's results files: append as runs finish, resume, rewrite in a canonical order, sidecars.

`bench.csv` gets one row per run, appended (and fsynced) as runs finish, so
a killed benchmark loses nothing and a rerun with the same `--out` skips the
finished runs; at the end the CSV and its `.traces.jsonl` are rewritten
atomically in a fixed order, so the same seeds give the same file whatever
the backend (wall time aside).

The results file is sacred (`check_out`, `OutLock`, `atomic_write`):

- `--out` must be a `.csv` path, so it is never one of its own sidecars
  (`.traces.jsonl`, `.md`, `_error.png`, `_ecdf.png`, `.lock`); it and its
  sidecars must each be absent or a regular file (never a symbolic link, a
  directory, a FIFO or a device, which are neither replaced nor read);
- an existing CSV must be a benchmark results file whose every complete row
  parses (a torn last line, from a killed run, is dropped); a malformed value
  is one error line naming the line and column, and the file is left as it is;
- one benchmark at a time per `--out`: the first holds an `fcntl` lock on
  `<out>.lock` for its whole run (and removes it when done), a second one is
  refused (exit code 2);
- a header that lacks a column its rows need (a factor's `err_` twin, a
  chain factor, a fixed column) or names one twice is refused, never
  rewritten with empty cells; a replaced file keeps its permissions;
- every file is replaced atomically (a temporary file in the same folder,
  fsynced, then `os.replace`), and a row appended as a run finishes is
  truncated away again if the write fails, so a full disk, a name too long or
  a directory in the way is one error line with nothing half-written.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import json
import os
import stat
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any

from search.bench.record import KEY_COLUMNS, Key, RunRow, header_problem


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
        "lock": out.with_name(f"{out.name}.lock"),
    }


def os_error(exc: OSError, what: str = "") -> BenchError:
    """A filesystem error as one line: the path and the system's words (e.g. "No space left on device")."""
    where = exc.filename if exc.filename is not None else what
    words = exc.strerror or errno.errorcode.get(exc.errno or 0, "") or str(exc)
    return BenchError(f"cannot write {str(where)!r}: {words}")


def _check_path(path: Path, role: str) -> None:
    """`path` is absent or a regular file that is not a symbolic link; else a BenchError."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    except NotADirectoryError as exc:
        raise BenchError(f"{role} {str(path)!r}: a file is in the way of its folder") from exc
    except OSError as exc:
        raise BenchError(f"{role} {str(path)!r}: {exc.strerror or exc}") from exc
    if stat.S_ISLNK(st.st_mode):
        raise BenchError(f"{role} {str(path)!r} is a symbolic link; give the file's own path")
    if stat.S_ISDIR(st.st_mode):
        raise BenchError(f"{role} {str(path)!r} is a directory; it must be a file the benchmark writes")
    if not stat.S_ISREG(st.st_mode):
        raise BenchError(f"{role} {str(path)!r} is not a regular file (a FIFO, socket or device); refusing to touch it")


def check_out(out: Path, default: str) -> None:
    """Refuse an `--out` the benchmark must not read or replace, before anything is written.

    Raises:
        BenchError: not valid UTF-8; not a `.csv` path; it or a sidecar is a link, a directory or a
            special file; a file is in the way of its folder; the folder is not
            writable; an existing CSV is foreign or malformed.
    """
    try:
        str(out).encode("utf-8")
    except UnicodeEncodeError as exc:  # bytes the file system encoding could not decode (surrogate escapes)
        raise BenchError(
            f"--out {os.fsencode(out)!r} is not valid UTF-8 (its reports name it); give a UTF-8 path"
        ) from exc
    try:
        is_dir = stat.S_ISDIR(os.lstat(out).st_mode)
    except (FileNotFoundError, NotADirectoryError):
        is_dir = False
    except OSError as exc:  # a name too long, a loop of links, ...
        raise BenchError(f"--out {str(out)!r}: {exc.strerror or exc}") from exc
    if is_dir:
        raise BenchError(f"--out {str(out)!r} is a directory; give a file path such as {default}")
    if out.suffix != ".csv":
        raise BenchError(f"--out {str(out)!r} must end in .csv (its reports are written beside it), e.g. {default}")
    folder = out.parent
    for parent in (folder, *folder.parents):
        if parent.exists() or parent.is_symlink():
            if not parent.is_dir():
                raise BenchError(f"--out {str(out)!r}: {str(parent)!r} is in the way of its folder (not a directory)")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise BenchError(f"--out {str(out)!r}: folder {str(parent)!r} is not writable")
            break
    _check_path(out, "--out")
    for name, path in sidecar_paths(out).items():
        _check_path(path, f"--out's {name} file")
    load_records(out)


def load_records(out: Path) -> tuple[list[str] | None, dict[Key, RunRow]]:
    """Finished runs in an existing CSV, by key; a torn last line (killed mid-write) is dropped.

    Raises:
        BenchError: the file is not a benchmark results file.
    """
    _check_path(out, "--out")
    if not out.exists():
        return None, {}
    try:
        text = out.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise BenchError(f"--out {str(out)!r} exists and is not a benchmark results file (not UTF-8 text)") from exc
    except OSError as exc:
        raise BenchError(f"--out {str(out)!r} cannot be read: {exc.strerror or exc}") from exc
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]  # a torn last line: the run it began was not finished
    reader = csv.DictReader(io.StringIO(text))
    try:
        header = list(reader.fieldnames or [])
    except csv.Error as exc:
        raise BenchError(f"--out {str(out)!r} exists and is not a benchmark results file ({exc})") from exc
    if header and (header[: len(KEY_COLUMNS)] != list(KEY_COLUMNS) or header[-1] != "wall_s"):
        raise BenchError(f"--out {str(out)!r} exists and is not a benchmark results file (header {header[:5]}...)")
    problem = header_problem(header) if header else ""
    if problem:
        raise BenchError(f"--out {str(out)!r} {problem}; restore it or give another --out (the file was left as it is)")
    records: dict[Key, RunRow] = {}
    try:
        for row in reader:
            line = reader.line_num
            if None in row or any(row.get(c) is None for c in header):
                raise BenchError(
                    f"--out {str(out)!r} line {line}: {len(header)} columns expected; fix or remove the row"
                )
            try:
                record = RunRow.from_row(row)
            except (ValueError, KeyError, TypeError, RecursionError) as exc:
                column = _bad_column(row)
                raise BenchError(
                    f"--out {str(out)!r} line {line}: malformed value"
                    + (f" in column {column!r}: {row[column]!r}" if column else f": {exc}")
                    + "; fix or remove the row (the file was left as it is)"
                ) from exc
            records[record.key] = record
    except csv.Error as exc:
        raise BenchError(f"--out {str(out)!r} line {reader.line_num}: {exc}; fix or remove the row") from exc
    return header or None, records


def _bad_column(row: dict[str, str]) -> str | None:
    """The first column whose value alone fails to parse, to name it in the error."""
    probes: dict[str, Callable[[str], Any]] = {
        "seed": int,
        "budget": int,
        "experiments": int,
        "falls": int,
        "best_fell": int,
        "best_value": float,
        "max_gravity_error": float,
        "wall_s": float,
        "box_low": lambda t: [float(v) for v in json.loads(t)],
        "box_high": lambda t: [float(v) for v in json.loads(t)],
        "env_options": _options_cell,
    }
    for column, parse in probes.items():
        if column in row:
            try:
                parse(row[column])
            except (ValueError, TypeError, RecursionError):
                return column
    return None


def _options_cell(text: str) -> None:
    from search.bench.record import parse_options

    parse_options(text)


def load_traces(path: Path) -> dict[Key, list[float]]:
    """The error traces in a `.traces.jsonl`, by run key; torn lines are skipped."""
    traces: dict[Key, list[float]] = {}
    _check_path(path, "--out's traces file")
    if not path.exists():
        return traces
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise BenchError(f"--out's traces file {str(path)!r} cannot be read: {exc}") from exc
    for line in text.splitlines():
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
    records: dict[Key, RunRow],
    traces: dict[Key, list[float]],
    *,
    envs: Sequence[str],
    strategies: Sequence[str],
) -> None:
    """Rewrite the CSV and traces atomically, in a fixed order (envs, options, budget, strategies, seeds)."""
    env_rank = {e: i for i, e in enumerate(envs)}
    strategy_rank = {s: i for i, s in enumerate(strategies)}
    keys = sorted(records, key=lambda k: order(k, env_rank, strategy_rank))

    def csv_text(fh: IO[str]) -> None:
        csv.DictWriter(fh, fieldnames=header, lineterminator="\n").writeheader()
        for k in keys:
            fh.write(_row_text(header, records[k].to_row()))

    def traces_text(fh: IO[str]) -> None:
        for k in keys:
            if k in traces:
                fh.write(json.dumps({"key": list(k), "trace": traces[k]}) + "\n")

    atomic_write(out, csv_text)
    atomic_write(sidecar_paths(out)["traces"], traces_text)


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path beside `path` (same suffix, so writers that infer the format from it work)
    that replaces `path` when the block succeeds (with `path`'s permissions, when it exists) and is removed
    when it fails."""
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        with contextlib.suppress(FileNotFoundError):  # a file replaced keeps its permissions (a 600 stays 600)
            os.chmod(tmp, stat.S_IMODE(os.lstat(path).st_mode) & 0o777)
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def atomic_write(path: Path, write: Callable[[IO[str]], None]) -> None:
    """Write a text file all or nothing: `write(fh)` into a temporary file, then `os.replace`."""
    with atomic_path(path) as tmp, tmp.open("x", newline="", encoding="utf-8") as fh:
        write(fh)


class ResultsWriter:
    """Appends finished runs: the trace first, then the CSV row, which marks the run done."""

    def __init__(self, out: Path, header: list[str]) -> None:
        self.out, self.header = out, header
        self.traces_path = sidecar_paths(out)["traces"]

    def write(self, record: RunRow, trace: dict[str, Any]) -> None:
        _append(self.traces_path, json.dumps(trace) + "\n")
        _append(self.out, _row_text(self.header, record.to_row()))


def _append(path: Path, text: str) -> None:
    """Append `text` and fsync; on failure (a full disk) cut the file back to where it was."""
    data = text.encode("utf-8")
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
    try:
        size = os.fstat(fd).st_size
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        except OSError:
            os.ftruncate(fd, size)
            raise
    finally:
        os.close(fd)


class OutLock:
    """An exclusive `fcntl` lock on `<out>.lock` for one benchmark's whole run; the lock file is removed at the end.

    The holder removes the file while it still holds the lock, so a second benchmark that opened the file
    before the removal finds, once it holds its lock, that the path no longer names the file it locked, and
    opens it again (the lock is on the file, not on its name).

    Raises:
        BenchError: another benchmark holds the lock (on entry).
    """

    def __init__(self, out: Path) -> None:
        self.path = sidecar_paths(out)["lock"]
        self.out = out
        self.fd: int | None = None

    def __enter__(self) -> OutLock:
        try:
            import fcntl
        except ImportError:  # no fcntl (Windows): no lock
            return self
        while self.fd is None:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
            except OSError as exc:
                raise os_error(exc, str(self.path)) from exc
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError as exc:
                os.close(fd)
                raise BenchError(
                    f"--out {str(self.out)!r} is in use by another oscid bench (it holds {self.path.name}); "
                    "wait for it to finish or give another --out"
                ) from exc
            if _same_file(fd, self.path):
                self.fd = fd
            else:  # its holder finished and removed it between our open and our lock: open the new one
                os.close(fd)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None:
            with contextlib.suppress(OSError):
                if _same_file(self.fd, self.path):
                    os.unlink(self.path)  # while locked: no one else holds a lock on it now
            os.close(self.fd)  # closing releases the lock
            self.fd = None


def _same_file(fd: int, path: Path) -> bool:
    """Whether `path` still names the open file `fd`."""
    try:
        st = os.lstat(path)
    except OSError:
        return False
    here = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (here.st_dev, here.st_ino)
