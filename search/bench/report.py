"""The benchmark's reports: a markdown table per env, and the error and ECDF figures."""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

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
            cells.append("-" if np.isnan(cor).all() else f"{np.nanmedian(cor):.2f}")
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


def plot(
    records: Sequence[RunRow],
    traces: dict[Key, list[float]],
    *,
    envs: Sequence[str],
    strategies: Sequence[str],
    error_png: Path,
    ecdf_png: Path,
) -> None:
    """Error versus experiments (median, quartiles over seeds) per env, and the ECDF of experiments to target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env_list = [e for e in envs if any(r.spec.env == e for r in records)] or sorted({r.spec.env for r in records})
    colours = {s: f"C{i}" for i, s in enumerate(strategies)}
    fig, axes = plt.subplots(1, len(env_list), figsize=(4.5 * len(env_list), 3.8), squeeze=False)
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
            # Markers on short traces: a run of one or two experiments (least squares) is a point, which
            # a line alone would not draw.
            marker = {"marker": "o", "markersize": 4} if length <= 20 else {}
            ax.plot(x, med, color=colours[s], label=s, **marker)
            ax.fill_between(x, q1, q3, color=colours[s], alpha=0.2)
        for target in TARGETS:
            ax.axhline(target, color="grey", lw=0.6, ls=":")
        ax.set_yscale("log")
        ax.set_title(env)
        ax.set_xlabel("experiments")
        ax.set_ylabel("max |f_g - 1| of best so far")
        ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(error_png, dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(TARGETS), figsize=(4.5 * len(TARGETS), 3.8), squeeze=False)
    for ax, target in zip(axes[0], TARGETS, strict=True):
        for s in strategies:
            rs = [r for r in records if r.spec.strategy == s]
            if not rs:
                continue
            met = np.sort([r.target_met(target) for r in rs if r.to_target.get(target) is not None])
            budget = max(r.spec.budget for r in rs)
            x = np.concatenate([[0], met, [budget]])
            y = np.concatenate([[0], np.arange(1, len(met) + 1), [len(met)]]) / len(rs)
            ax.step(x, y, where="post", color=colours[s], label=s)
        ax.set_ylim(0, 1.02)
        ax.set_title(f"target max |f_g - 1| <= {target:g}, all envs")
        ax.set_xlabel("experiments")
        ax.set_ylabel("fraction of runs")
        ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(ecdf_png, dpi=110)
    plt.close(fig)
