"""The benchmark's reports: a markdown table per env, and the error and ECDF figures."""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from search.bench.record import TARGETS, Key, RunRow


@contextmanager
def _quiet_nan() -> Iterator[None]:
    """Silence numpy's all-NaN warnings (a strategy with no estimate yet at some k)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


def summarize(records: Iterable[RunRow], *, envs: Sequence[str], strategies: Sequence[str]) -> str:
    """The markdown tables, one per env (and env options / budget)."""
    groups: dict[tuple[str, str, str], dict[str, list[RunRow]]] = {}
    for r in records:
        group = (r.spec.env, r.spec.options_json, str(r.spec.budget))
        groups.setdefault(group, {}).setdefault(r.spec.strategy, []).append(r)
    env_rank = {e: i for i, e in enumerate(envs)}
    parts = []
    for env, options, budget in sorted(groups, key=lambda g: (env_rank.get(g[0], 99), g[0], g[1], int(g[2]))):
        title = f"### {env}, budget {budget} experiments per run"
        if options != "{}":
            title += f", env options `{options}`"
        lines = [
            title,
            "",
            "| strategy | seeds | max gravity error: median [min, max] | to 1e-2: met, median exp., ERT "
            "| to 1e-3: met, median exp., ERT | falls: median [min, max] | max Coriolis error: median | "
            "experiments: median | wall s: median |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        by_strategy = groups[(env, options, budget)]
        order = [s for s in strategies if s in by_strategy] + sorted(set(by_strategy) - set(strategies))
        for s in order:
            rs = by_strategy[s]
            errs = np.array([r.max_gravity_error for r in rs])
            falls = np.array([float(r.falls) for r in rs])
            used = np.array([float(r.experiments) for r in rs])
            failed = sum(1 for r in rs if r.failed)
            seeds = f"{len(rs)} ({failed} failed)" if failed else str(len(rs))
            cells = [s, seeds, f"{np.median(errs):.2e} [{errs.min():.1e}, {errs.max():.1e}]"]
            for target in TARGETS:
                met = np.array([r.target_met(target) for r in rs])
                ok = ~np.isnan(met)
                if ok.any():
                    # COCO's expected running time: all experiments spent (to the
                    # target, or the whole run when missed) over the successes.
                    ert = (met[ok].sum() + used[~ok].sum()) / ok.sum()
                    cells.append(f"{ok.sum()}/{len(rs)}, {np.median(met[ok]):.0f}, {ert:.0f}")
                else:
                    cells.append(f"0/{len(rs)}, -, -")
            cells.append(f"{np.median(falls):.0f} [{falls.min():.0f}, {falls.max():.0f}]")
            cor = np.array([math.nan if r.max_coriolis_error is None else r.max_coriolis_error for r in rs])
            median_cor = np.nanmedian(cor) if not np.isnan(cor).all() else math.nan
            cells.append(
                "-" if math.isnan(median_cor) else f"{median_cor:.2f}" if median_cor >= 0.01 else f"{median_cor:.1e}"
            )
            cells.append(f"{np.median(used):.0f}")
            cells.append(f"{np.median([r.wall_s for r in rs]):.1f}")
            lines.append("| " + " | ".join(cells) + " |")
        parts.append("\n".join(lines))
    note = (
        "Max gravity error: max over gravity factors of |f_g - 1| of the factors each run returned. "
        "To 1e-k: runs (seeds) whose best-so-far standing factors reached that error, the median "
        "experiments they needed, and COCO's expected running time (experiments spent by all runs "
        "until success or budget, over successes). Coriolis factors are weakly identifiable "
        "(docs/method.md section 5): their error is reported, not targeted. A failed run (the strategy "
        "raised, its message in the CSV's error column) counts as error inf."
    )
    return "\n\n".join(parts) + "\n\n" + note + "\n"


#: Line styles and markers, one pair per strategy (with its colour), so that curves that coincide
#: (response-fit and least-squares both meet the targets at once) stay visible: the later one is drawn
#: thinner and dashed over the earlier one, each with its own markers.
LINE_STYLES = ("-", "--", "-.", ":")
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">")


def strategy_styles(strategies: Sequence[str]) -> dict[str, dict[str, Any]]:
    """matplotlib keywords per strategy: colour, line style, marker, and a width that falls with the index."""
    return {
        s: {
            "color": f"C{i % 10}",
            "ls": LINE_STYLES[i % len(LINE_STYLES)],
            "marker": MARKERS[i % len(MARKERS)],
            "lw": max(1.0, 2.8 - 0.3 * i),
            "markersize": 5,
            "markerfacecolor": "none" if i % 2 else f"C{i % 10}",
        }
        for i, s in enumerate(strategies)
    }


def _first_answer(med: np.ndarray) -> int | None:
    """The experiment (1-based) at which the median first has an answer, None if never."""
    finite = np.flatnonzero(np.isfinite(med))
    return int(finite[0]) + 1 if finite.size else None


def _outside_legend(fig: Any, handles: list[Any], labels: list[str], note: str) -> None:
    """One legend for the figure, below the panels (outside the data), headed by `note`; saved with
    `bbox_inches="tight"`, which takes it in."""
    fig.tight_layout()
    legend = fig.legend(
        handles,
        labels,
        loc="upper center",
        bbox_to_anchor=(0.5, 0.0),
        ncol=min(4, max(1, len(labels))),
        fontsize="small",
        frameon=False,
        title=note,
        title_fontsize="x-small",
    )
    legend.get_title().set_color("0.3")


def plot(
    records: Sequence[RunRow],
    traces: dict[Key, list[float]],
    *,
    envs: Sequence[str],
    strategies: Sequence[str],
    error_png: Path,
    ecdf_png: Path,
) -> None:
    """Error versus experiments (median, quartiles over seeds) per env, and the ECDF of experiments to target.

    Both figures carry one legend outside the panels and a note saying what the
    lines, bands and dotted lines are. A strategy whose first answer comes after
    experiment 1 (bisection answers once its brackets close; least squares after
    its excitation run) is named in the legend with that experiment, and its
    curve starts there, at a marker.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    env_list = [e for e in envs if any(r.spec.env == e for r in records)] or sorted({r.spec.env for r in records})
    styles = strategy_styles(strategies)
    fig, axes = plt.subplots(1, len(env_list), figsize=(4.6 * len(env_list), 3.8), squeeze=False)
    handles: dict[str, Any] = {}
    starts: dict[str, set[int]] = {}
    for ax, env in zip(axes[0], env_list, strict=True):
        for s in strategies:
            found = [traces.get(r.key) for r in records if r.spec.env == env and r.spec.strategy == s]
            ts = [t for t in found if t]
            if not ts:
                continue
            length = max(len(t) for t in ts)
            # A run that stopped early keeps its last error.
            m = np.array([t + [t[-1]] * (length - len(t)) for t in ts], dtype=float)
            m = np.where(np.isfinite(m), m, np.nan)
            x = np.arange(1, length + 1)
            with np.errstate(all="ignore"), _quiet_nan():
                q1, med, q3 = np.nanpercentile(m, [25, 50, 75], axis=0)
            first = _first_answer(med)
            if first is not None and first > 1:
                starts.setdefault(s, set()).add(first)
            style = dict(styles[s])
            # Markers at the first answer and every few experiments after it; every point on a short trace
            # (a run of one or two experiments is a point, which a line alone would not draw).
            start = (first or 1) - 1
            style["markevery"] = slice(start, None, 1 if length <= 20 else max(1, (length - start) // 6))
            (line,) = ax.plot(x, med, **style)
            handles.setdefault(s, line)
            ax.fill_between(x, q1, q3, color=style["color"], alpha=0.15, lw=0)
        for target, ls in zip(TARGETS, (":", (0, (1, 4))), strict=True):
            ax.axhline(target, color="0.35", lw=0.9, ls=ls)
            ax.annotate(
                f"target {target:g}",
                (1.0, target),
                xycoords=("axes fraction", "data"),
                xytext=(-2, 2),
                textcoords="offset points",
                ha="right",
                va="bottom",
                fontsize="x-small",
                color="0.35",
            )
        ax.set_yscale("log")
        ax.set_title(env)
        ax.set_xlabel("experiments")
        ax.set_ylabel("max |f_g - 1| of best so far")
    labels = []
    for s in handles:
        k = starts.get(s)
        at = "" if not k else f"{min(k)}" if len(k) == 1 else f"{min(k)}-{max(k)}, by env"
        labels.append(f"{s} (first answer at experiment {at})" if at else s)
    band = Line2D([], [], color="0.5", lw=6, alpha=0.3)
    note = (
        "line: median over seeds; shaded band: quartiles (25-75 %) over seeds; dotted lines: the targets 1e-2, 1e-3.\n"
        "A curve starts at the strategy's first answer: before it, no standing estimate exists (error inf)."
    )
    _outside_legend(fig, [*handles.values(), band], [*labels, "quartiles over seeds"], note)
    fig.savefig(error_png, dpi=110, bbox_inches="tight")
    plt.close(fig)

    fig, axes = plt.subplots(1, len(TARGETS), figsize=(4.6 * len(TARGETS), 3.8), squeeze=False)
    handles = {}
    for ax, target in zip(axes[0], TARGETS, strict=True):
        for s in strategies:
            rs = [r for r in records if r.spec.strategy == s]
            if not rs:
                continue
            met = np.sort([r.target_met(target) for r in rs if r.to_target.get(target) is not None])
            budget = max(r.spec.budget for r in rs)
            x = np.concatenate([[1], met, [budget]])  # no run meets a target before its first experiment
            y = np.concatenate([[0], np.arange(1, len(met) + 1), [len(met)]]) / len(rs)
            (line,) = ax.step(x, y, where="post", **styles[s])
            handles.setdefault(s, line)
        ax.set_ylim(0, 1.04)
        ax.set_xscale("log")  # as COCO draws them: strategies that meet a target in 1, 2 or 3 experiments part
        ax.set_title(f"target max |f_g - 1| <= {target:g}, all envs")
        ax.set_xlabel("experiments (log scale)")
        ax.set_ylabel("fraction of runs that met it")
    note = "Each step: one run (env, seed) reaching the target after that many experiments; flat: never met."
    _outside_legend(fig, list(handles.values()), list(handles), note)
    fig.savefig(ecdf_png, dpi=110, bbox_inches="tight")
    plt.close(fig)
