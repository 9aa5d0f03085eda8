"""One benchmark run: what to run (`RunSpec`) and what it gave (`RunRow`, one CSV row).

`RunRow` is typed; `to_row` writes the CSV strings (floats as `repr`, so
they read back to the bit) and `from_row` reads them back, so a resumed
benchmark rewrites exactly the rows it read.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from osc_env.core.space import FactorSpace

TARGETS = (1e-2, 1e-3)

KEY_COLUMNS = ("strategy", "env", "seed", "budget", "env_options")
RUN_COLUMNS = (
    "experiments",
    "falls",
    "best_value",
    "best_fell",
    "max_gravity_error",
    "max_coriolis_error",
    "experiments_to_1e-2",
    "experiments_to_1e-3",
    "box_low",
    "box_high",
    "error",
)

Key = tuple[str, str, str, str, str]

#: The key, in the `env_options` cell, of the digest of the files an env reads (`search.bench.inputs`): not an
#: env option (no env takes it), written only for an env that reads files, so the other cells stay as they were.
INPUTS_KEY = "inputs_sha256"
#: The columns every results file has besides the factor columns (a factor may not be named like one).
FIXED_COLUMNS = (*KEY_COLUMNS, *RUN_COLUMNS, "wall_s")
#: The names of the planar chains' factor columns (`f_g1`, `f_c2`, ...).
CHAIN_FACTOR = re.compile(r"f_[gc][0-9]+")


def target_column(target: float) -> str:
    """The CSV column of experiments until `target` was met, e.g. `experiments_to_1e-2`."""
    return f"experiments_to_{target:.0e}".replace("e-0", "e-")


def options_json(options: Mapping[str, Any], inputs: str = "") -> str:
    """Env options as the canonical JSON of the `env_options` column, with the digest of the files the env
    reads (`inputs`, under `INPUTS_KEY`) when there is one."""
    cell = dict(options)
    if inputs:
        cell[INPUTS_KEY] = inputs
    return json.dumps(cell, sort_keys=True, separators=(",", ":"))


def parse_options(text: str) -> tuple[dict[str, Any], str]:
    """The env options and the inputs digest of an `env_options` cell (the inverse of `options_json`).

    Raises:
        ValueError: the cell is not a JSON object, or its digest is not a string.
    """
    options = json.loads(text)
    if not isinstance(options, dict):
        raise ValueError(f"env_options must be a JSON object of env options, got a {type(options).__name__}")
    inputs = options.pop(INPUTS_KEY, "")
    if not isinstance(inputs, str):
        raise ValueError(f"env_options' {INPUTS_KEY} must be a string, got {inputs!r}")
    return options, inputs


def factor_name_clash(name: str) -> str:
    """Why an arm's factor (body) name cannot be a results column, "" when it can.

    Its columns are `name` and `err_name`: a name equal to a fixed column (`seed`, `error`, ...), a chain
    factor's (`f_g1`) or one that starts with `err_` would share or mimic another column.
    """
    if name in FIXED_COLUMNS:
        return f"it is the results column {name!r}"
    if CHAIN_FACTOR.fullmatch(name):
        return f"it is the planar chains' factor column {name!r}"
    if name.startswith("err_"):
        return "names that start with 'err_' are the error columns"
    if name == "":
        return "it is empty"
    return ""


@dataclass(frozen=True)
class RunSpec:
    """One run of the benchmark."""

    strategy: str
    env: str
    seed: int
    budget: int
    env_options: dict[str, Any] = field(default_factory=dict)
    #: The digest of the files the env reads (its model, the files that includes, its assets), "" for none:
    #: part of the key, so that a resumed run is the same model, not the same path (`search.bench.inputs`).
    inputs: str = ""

    @property
    def options_json(self) -> str:
        return options_json(self.env_options, self.inputs)

    @property
    def key(self) -> Key:
        return (self.strategy, self.env, str(self.seed), str(self.budget), self.options_json)


def chain_factor_names(max_links: int) -> list[str]:
    """The factor names of planar chains of up to `max_links` links: gravity first, then Coriolis."""
    space = FactorSpace.for_chain(max_links)
    gravity = [c for c, g in zip(space.names, space.gravity, strict=True) if g]
    return gravity + [c for c, g in zip(space.names, space.gravity, strict=True) if not g]


def factor_columns(names: Sequence[str]) -> list[str]:
    """The factor and error columns for these factor names (each once, in order): factors, then errors."""
    ordered = list(dict.fromkeys(names))
    return ordered + [f"err_{c}" for c in ordered]


def header_for(names: Sequence[str]) -> list[str]:
    """The CSV header for runs whose factors are among `names` (a chain's `f_g*`, `f_c*`, an arm's bodies)."""
    return [*KEY_COLUMNS, *RUN_COLUMNS, *factor_columns(names), "wall_s"]


def header_problem(header: Sequence[str]) -> str:
    """What a results file's header lacks that its rows need (a rewrite would write those cells empty), or ""
    when nothing: every fixed column (`FIXED_COLUMNS`) once; each factor column with its `err_` twin; the planar
    chains' factor columns complete up to the largest chain (`f_g1` .. `f_gN`, `f_c2` .. `f_cN`)."""
    twice = next((c for i, c in enumerate(header) if c in header[:i]), None)
    if twice is not None:
        return f"has the column {twice!r} twice; a results file names each column once"
    missing = [c for c in FIXED_COLUMNS if c not in header]
    factors = [c for c in header if c not in FIXED_COLUMNS]
    missing += [f"err_{c}" for c in factors if not c.startswith("err_") and f"err_{c}" not in header]
    missing += [c[len("err_") :] for c in factors if c.startswith("err_") and c[len("err_") :] not in header]
    chain = [c for c in factors if CHAIN_FACTOR.fullmatch(c)]
    if chain and not missing:
        missing = [c for c in chain_factor_names(max(int(c[3:]) for c in chain)) if c not in header]
    return f"lacks the column {missing[0]!r}, which its rows need" if missing else ""


def factor_names_in_header(header: Sequence[str]) -> list[str]:
    """The factor names a header has columns for, in its order."""
    return [c[len("err_") :] for c in header if c.startswith("err_")]


def _float_text(x: float | None) -> str:
    return "" if x is None else repr(float(x))


def _float_of(text: str) -> float | None:
    return None if text == "" else float(text)


def _int_of(text: str) -> int | None:
    return None if text == "" else int(text)


@dataclass(frozen=True)
class RunRow:
    """The outcome of one run: one CSV row.

    Attributes:
        spec: the run.
        experiments: experiments used.
        falls: experiments that fell.
        best_value: the objective value of the answer (inf for a failed run).
        best_fell: whether the answer's experiment fell (True for a failed run; False for an
            estimate that no experiment ran at, whose best_value is NaN).
        max_gravity_error: the headline metric of the answer (inf for a failed run).
        max_coriolis_error: the max Coriolis error, None without Coriolis factors.
        to_target: experiments until each of `TARGETS` was met, None if never.
        box_low: the run's search box, low corner.
        box_high: its high corner.
        error: the exception of a failed run ("" when it ran).
        factors: the answer, by factor name (None for a failed run).
        errors: |f - 1| per factor name (None for a failed run).
        wall_s: seconds the search took.
    """

    spec: RunSpec
    experiments: int
    falls: int
    best_value: float
    best_fell: bool
    max_gravity_error: float
    max_coriolis_error: float | None
    to_target: dict[float, int | None]
    box_low: list[float]
    box_high: list[float]
    error: str
    factors: dict[str, float | None]
    errors: dict[str, float | None]
    wall_s: float

    @property
    def key(self) -> Key:
        return self.spec.key

    @property
    def failed(self) -> bool:
        return self.error != ""

    def to_row(self) -> dict[str, str]:
        """The CSV row, every cell a string."""
        row = dict(zip(KEY_COLUMNS, self.key, strict=True))
        row.update(
            {
                "experiments": str(self.experiments),
                "falls": str(self.falls),
                "best_value": repr(float(self.best_value)),
                "best_fell": str(int(self.best_fell)),
                "max_gravity_error": repr(float(self.max_gravity_error)),
                "max_coriolis_error": _float_text(self.max_coriolis_error),
                "box_low": json.dumps([float(v) for v in self.box_low]),
                "box_high": json.dumps([float(v) for v in self.box_high]),
                "error": self.error,
            }
        )
        for target in TARGETS:
            met = self.to_target.get(target)
            row[target_column(target)] = "" if met is None else str(met)
        for name in self.factors:
            row[name] = _float_text(self.factors[name])
            row[f"err_{name}"] = _float_text(self.errors[name])
        row["wall_s"] = f"{self.wall_s:.3f}"
        return row

    @classmethod
    def from_row(cls, row: Mapping[str, str]) -> RunRow:
        """Read a row written by `to_row` back (unknown columns are ignored)."""
        options, inputs = parse_options(row["env_options"])
        spec = RunSpec(row["strategy"], row["env"], int(row["seed"]), int(row["budget"]), options, inputs)
        names = [c[len("err_") :] for c in row if c.startswith("err_") and row[c] is not None]
        present = [n for n in names if row.get(n, "") != "" or row.get(f"err_{n}", "") != ""]
        return cls(
            spec=spec,
            experiments=int(row["experiments"]),
            falls=int(row["falls"]),
            best_value=float(row["best_value"]),
            best_fell=bool(int(row["best_fell"])),
            max_gravity_error=float(row["max_gravity_error"]),
            max_coriolis_error=_float_of(row["max_coriolis_error"]),
            to_target={t: _int_of(row[target_column(t)]) for t in TARGETS},
            box_low=[float(v) for v in json.loads(row["box_low"])],
            box_high=[float(v) for v in json.loads(row["box_high"])],
            error=row["error"],
            factors={n: _float_of(row[n]) for n in present},
            errors={n: _float_of(row[f"err_{n}"]) for n in present},
            wall_s=float(row["wall_s"]),
        )

    def target_met(self, target: float) -> float:
        """Experiments to `target` as a float, NaN when never met (for the tables)."""
        met = self.to_target.get(target)
        return math.nan if met is None else float(met)


RunRecord = RunRow  # the old name, kept for code written against it
