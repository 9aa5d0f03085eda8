"""A learned searcher for `OscIdSearch-*`: an amortised estimator of each gravity factor's cliff.

The searcher keeps the session's history as the env's observations report
it (for each experiment: the factors it chose, whether the arm fell, the
fraction of the horizon it ran, the per-joint frequencies and amplitudes) and
a small network (`QuantileNet`, an MLP evaluated in numpy float64, so its
output is the same to the bit on every run) maps a fixed-size summary of that
history (`features`) to two quantiles of each factor's distance to its cliff,
d_a = log(r_a / f*_a), measured from the reference r (the standing experiment
with the lowest mean frequency so far, the env's own answer; the box's high
corner before any stood). The next action is r_a exp(-d_a) at the lower
quantile `q` of that distance: the network itself says how far it may step so
that it lands short of the cliff with probability about 1 - q (the margin is
learned by quantile regression, `baselines/searcher_train.py`, not written by
hand). There is no bisection or secant inside: no bracket is halved, no root
is solved; the step is the network's output.

Features are normalised for a network that must work from 1 down to 1e-6 of
distance: frequencies and amplitudes as log10, factor offsets from the
reference as a signed log10, targets as log10 of the distance.

The file format (`.npz`, no pickle): the weights `w0, b0, w1, b1, ...`, and
`meta` (JSON: env id, session length, quantiles, history slots, training
command and seed).
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

#: Slots of recent experiments the features hold (most recent first).
RECENT = 4
#: log10 floor of a distance (targets and the signed log of offsets).
LOG_FLOOR = -7.0
#: Which standing experiment distances are measured from (and the searcher's answer): the one with the
#: lowest mean frequency (the env's answer), or the last one that stood (every step goes down from the
#: reference, so it is the lowest on every factor; on 2- and 3-DOF the mean of the per-joint crossing
#: frequencies does not always fall with the factors).
REFERENCE_RULES = ("lowest-frequency", "last-standing")
#: Where the shipped searchers are.
SEARCHER_DIR = Path(__file__).resolve().parent / "searchers"


def shipped_path(env_id: str) -> Path:
    """The shipped searcher of `env_id` (e.g. baselines/searchers/oscidsearch_1dof.npz)."""
    return SEARCHER_DIR / f"{env_id.lower().replace('-', '_')}.npz"


def feature_size(n: int) -> int:
    """Input size of the network for n links: progress, the reference and RECENT + 1 experiment slots."""
    return 1 + (3 + 3 * n) + (RECENT + 1) * (3 + 3 * n)


def _slog(u: np.ndarray) -> np.ndarray:
    """Signed log10 of offsets, 0 at |u| <= 1e-7 and +-1 at |u| = 1."""
    mag = np.clip((np.log10(np.abs(u) + 1e-300) - LOG_FLOOR) / -LOG_FLOOR, 0.0, None)
    return np.sign(u) * mag


def _measured(entries: np.ndarray, n: int) -> np.ndarray:
    """(2n,) log10 frequencies and amplitudes of one experiment's observation entries, / 3."""
    freq = 4.0 * np.arctanh(np.clip(entries[3 : 3 + n], 0.0, 1.0 - 1e-7))
    amp = entries[3 + n : 3 + 2 * n] * (math.pi / 2)
    return np.concatenate([np.log10(freq + 1e-6), np.log10(amp + 1e-9)]) / 3.0


class History:
    """One session as the searcher saw it: its own factors and the observation entries of each experiment."""

    def __init__(
        self, n: int, low: np.ndarray, high: np.ndarray, session_length: int, rule: str = "lowest-frequency"
    ) -> None:
        if rule not in REFERENCE_RULES:
            raise ValueError(f"reference rule must be one of {list(REFERENCE_RULES)}, got {rule!r}")
        self.n, self.low, self.high, self.session_length, self.rule = n, low, high, session_length, rule
        self.factors: list[np.ndarray] = []
        self.entries: list[np.ndarray] = []  # (2n + 3,) float32 observation entries per experiment
        self.ref: int | None = None  # index of the standing experiment with the lowest mean frequency
        self.fall: int | None = None  # index of the fall that ran longest

    def add(self, factors: np.ndarray, entries: np.ndarray) -> None:
        """Record one experiment: the factors run and its observation entries (`search_env.result_entries`)."""
        e = np.asarray(entries, dtype=np.float64)
        self.factors.append(np.asarray(factors, dtype=np.float64).copy())
        self.entries.append(e)
        i = len(self.entries) - 1
        if e[0] > 0.5:
            if self.fall is None or e[1] > self.entries[self.fall][1]:
                self.fall = i
        elif self.ref is None or self.rule == "last-standing" or e[2] < self.entries[self.ref][2]:
            self.ref = i

    @property
    def reference(self) -> np.ndarray:
        """(n,) the factors distances are measured from: the env's answer (the high corner before one)."""
        return self.high.copy() if self.ref is None else self.factors[self.ref].copy()

    def _slot(self, i: int | None, r: np.ndarray) -> np.ndarray:
        n = self.n
        out = np.zeros(3 + 3 * n)
        if i is None:
            return out
        e = self.entries[i]
        out[0] = 1.0
        out[1 : 1 + n] = _slog(np.log(self.factors[i] / r))
        out[1 + n : 3 + n] = e[:2]
        out[3 + n :] = _measured(e, n)
        return out

    def features(self) -> np.ndarray:
        """(feature_size(n),) the network's input."""
        n, r = self.n, self.reference
        ref = np.zeros(3 + 3 * n)
        ref[:n] = 2.0 * (r - self.low) / (self.high - self.low) - 1.0
        if self.ref is not None:
            ref[n] = 1.0
            ref[n + 1] = self.entries[self.ref][2]
            ref[n + 2] = sum(e[0] > 0.5 for e in self.entries) / self.session_length  # falls so far
            ref[n + 3 :] = _measured(self.entries[self.ref], n)
        parts = [np.array([len(self.entries) / self.session_length]), ref, self._slot(self.fall, r)]
        recent = list(range(len(self.entries) - 1, -1, -1))[:RECENT]
        parts += [self._slot(i, r) for i in recent] + [np.zeros(3 + 3 * n)] * (RECENT - len(recent))
        return np.concatenate(parts)


def distance_target(reference: np.ndarray, optimum: np.ndarray, standoff: float = 0.0) -> np.ndarray:
    """(n,) the training target: log10 of each factor's distance to its aim, floored at LOG_FLOOR.

    The aim is `standoff` above the cliff, f*_a (1 + standoff): closer than
    about 1e-4 the push's amplitude (about push / omega) leaves the fall
    window of a 3-DOF arm that is stable (docs/method.md section 6), so
    stepping closer costs falls and buys no precision.
    """
    d = np.log(np.asarray(reference, dtype=float) / np.asarray(optimum, dtype=float)) - math.log1p(standoff)
    return np.log10(np.maximum(d, 10.0**LOG_FLOOR))


class QuantileNet:
    """The MLP in numpy float64: ReLU hidden layers, output (n, len(quantiles)) of log10 distances."""

    def __init__(self, weights: list[np.ndarray], meta: dict[str, Any]) -> None:
        """Takes the weights `w0, b0, w1, b1, ...` and the meta (`n_links`, `quantiles`, `step_quantile`, ...).

        Raises:
            ValueError: the meta lacks what the searcher reads or the weights are not an MLP of its sizes.
        """
        if not isinstance(meta, dict):
            raise ValueError(f"its meta must be a JSON object, got a {type(meta).__name__}")
        missing = [k for k in ("n_links", "quantiles", "step_quantile") if k not in meta]
        if missing:
            raise ValueError(f"its meta lacks {missing[0]!r} (a searcher file has n_links, quantiles, step_quantile)")
        n, quantiles, step = meta["n_links"], meta["quantiles"], meta["step_quantile"]
        if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
            raise ValueError(f"its meta's n_links must be an integer >= 1, got {n!r}")
        if not (
            isinstance(quantiles, list)
            and quantiles
            and all(isinstance(q, (int, float)) and not isinstance(q, bool) and 0 < q < 1 for q in quantiles)
        ):
            raise ValueError(f"its meta's quantiles must be a list of numbers in (0, 1), got {quantiles!r}")
        if step not in quantiles:
            raise ValueError(f"its meta's step_quantile {step!r} is not one of its quantiles {quantiles}")
        if meta.get("reference", REFERENCE_RULES[0]) not in REFERENCE_RULES:
            raise ValueError(f"its meta's reference {meta['reference']!r} is not one of {list(REFERENCE_RULES)}")
        self.weights = [np.asarray(w, dtype=np.float64) for w in weights]
        self.meta = meta
        self.n = n
        self.quantiles = [float(x) for x in quantiles]
        _check_layers(self.weights, feature_size(n), n * len(quantiles), n)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """(B, n, Q) log10 distances for features x of shape (B, feature_size(n))."""
        h = np.atleast_2d(np.asarray(x, dtype=np.float64))
        layers = len(self.weights) // 2
        for i in range(layers):
            h = h @ self.weights[2 * i] + self.weights[2 * i + 1]
            if i < layers - 1:
                h = np.maximum(h, 0.0)
        return (h * 3.0 - 3.0).reshape(len(h), self.n, len(self.quantiles))

    def save(self, path: str | Path) -> None:
        """Write the `.npz` file (weights and JSON meta, no pickle)."""
        arrays: dict[str, Any] = {f"w{i}": w.astype(np.float32) for i, w in enumerate(self.weights)}
        arrays["meta"] = np.array(json.dumps(self.meta, sort_keys=True))
        np.savez_compressed(path, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> QuantileNet:
        """Read a file written by `save`; a ValueError naming the path when it is not one."""
        try:
            with np.load(path, allow_pickle=False) as z:
                if "meta" not in z.files:
                    raise ValueError("it has no meta")
                meta = json.loads(str(z["meta"]))
                count = len([k for k in z.files if k.startswith("w")])
                weights = [z[f"w{i}"] for i in range(count)]
            return cls(weights, meta)
        except EOFError:
            raise ValueError(f"not a searcher file: {str(path)!r} (it is empty)") from None
        except zipfile.BadZipFile as exc:
            raise ValueError(f"not a searcher file: {str(path)!r} (not a whole .npz: {exc}; truncated?)") from None
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(f"not a searcher file: {str(path)!r} ({' '.join(str(exc).split())})") from None


class LearnedSearcher:
    """The searcher on one env: `reset()`, then `act()` before each experiment and `observe()` after it.

    Args:
        net: the trained network.
        low, high: (n,) the env's action box.
        session_length: K of the env's sessions.
    """

    def __init__(self, net: QuantileNet, low: np.ndarray, high: np.ndarray, session_length: int) -> None:
        self.net = net
        self.n = net.n
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        self.session_length = int(session_length)
        self.q_index = net.quantiles.index(float(net.meta["step_quantile"]))
        self.rule = str(net.meta.get("reference", "lowest-frequency"))
        self.history = History(self.n, self.low, self.high, self.session_length, self.rule)

    def reset(self) -> None:
        """Start a new session (forget the history)."""
        self.history = History(self.n, self.low, self.high, self.session_length, self.rule)

    def act(self) -> np.ndarray:
        """(n,) the next factors: the reference stepped down to the `step_quantile` distance of the cliff."""
        out = self.net(self.history.features()[None])[0, :, self.q_index]
        return propose(self.history.reference, out, self.low, self.high)

    def observe(self, factors: np.ndarray, obs: np.ndarray) -> None:
        """Record the experiment just run from the env's observation after it."""
        n = self.n
        o = np.asarray(obs, dtype=np.float64)
        self.history.add(factors, np.concatenate([o[n + 1 : n + 4], o[3 * n + 8 : 5 * n + 8]]))

    def estimate(self) -> np.ndarray:
        """(n,) the median estimate of the cliff (f*, nominal coordinates) from the history so far."""
        med = self.net.quantiles.index(0.5) if 0.5 in self.net.quantiles else self.q_index
        out = self.net(self.history.features()[None])[0, :, med]
        return self.history.reference * np.exp(-(10.0**out))


def _check_layers(weights: list[np.ndarray], inputs: int, outputs: int, n: int) -> None:
    """Refuse weights that are not an MLP from `inputs` features to `outputs` numbers (n links x quantiles)."""
    if len(weights) < 2 or len(weights) % 2:
        raise ValueError(f"its weights must be pairs w0, b0, w1, b1, ...; got {len(weights)} arrays")
    width = inputs
    for i in range(0, len(weights), 2):
        w, b = weights[i], weights[i + 1]
        if i == 0 and (w.ndim != 2 or w.shape[0] != width):
            raise ValueError(f"its network takes {w.shape[:1]} features, this code makes {width} for {n} links")
        if w.ndim != 2 or w.shape[0] != width or b.shape != (w.shape[1],):
            expected = f"({width}, k) and (k,)"
            raise ValueError(f"its layer {i // 2} has shapes {w.shape} and {b.shape}, expected {expected}")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise ValueError(f"its layer {i // 2} has weights that are not finite")
        width = w.shape[1]
    if width != outputs:
        raise ValueError(f"its network outputs {width} numbers; {n} links x its quantiles need {outputs}")


def propose(reference: np.ndarray, log10_distance: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """(..., n) the factors a log10 distance below the reference, inside the box."""
    return np.clip(reference * np.exp(-(10.0 ** np.asarray(log10_distance))), low, high)


def run_session(env: Any, searcher: LearnedSearcher, seed: int) -> dict[str, Any]:
    """One session of the searcher on the robot `env.reset(seed=seed)` draws; the env's last info."""
    obs, _ = env.reset(seed=seed)
    searcher.reset()
    info: dict[str, Any] = {}
    done = False
    while not done:
        action = searcher.act()
        obs, _, terminated, truncated, info = env.step(action)
        searcher.observe(action, obs)
        done = terminated or truncated
    return info
