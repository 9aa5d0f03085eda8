"""The registry of search strategies and identifiers, by name, with lazy "module:Class" entry points.

Like Gymnasium's env registry: a name maps to the module and class that
implement it, and nothing is imported until the name is asked for, so
listing the names (`names()`, `"grid" in STRATEGIES`) imports no strategy,
and a baseline's heavy extra (torch, cvxpy, `mujoco[sysid]`) is loaded only
when that baseline is built. Built-in strategies and baselines register the
same way; `register(name)` adds a class defined at run time (a decorator).
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
from collections.abc import Callable, Iterator, Mapping
from typing import Any, TypeVar

from search.base import Searcher

#: name -> "module:Class", the built-in strategies and the baselines.
ENTRY_POINTS: dict[str, str] = {
    "grid": "search.strategies.grid:Grid",
    "bisection": "search.strategies.bisection:Bisection",
    "cmaes": "search.strategies.cmaes:CMAES",
    "random": "search.strategies.random_search:RandomSearch",
    "response-fit": "search.strategies.response_fit:ResponseFit",
    "response-fit-friction": "search.strategies.response_fit:ResponseFitFriction",
    "secant": "search.strategies.secant:Secant",
    "least-squares": "baselines.least_squares:LeastSquaresStrategy",
    "mujoco-sysid": "baselines.sysid:MujocoSysidStrategy",
    "rl-ppo": "baselines.rl:PPOStrategy",
    "rl-sac": "baselines.rl:SACStrategy",
}

#: Names whose modules need an optional extra, and the extra.
EXTRAS: dict[str, str] = {"least-squares": "ls", "mujoco-sysid": "sysid", "rl-ppo": "rl", "rl-sac": "rl"}

#: The modules each extra installs (found without importing them: `importlib.util.find_spec`).
#: `sysid` is MuJoCo's own `mujoco[sysid]` extra, whose modules `mujoco.sysid` imports.
EXTRA_MODULES: dict[str, tuple[str, ...]] = {
    "ls": ("cvxpy",),
    "rl": ("stable_baselines3", "torch"),
    "sysid": ("absl", "jinja2", "plotly", "tabulate", "yaml"),
    "ray": ("ray",),
}

_loaded: dict[str, type[Searcher]] = {}

S = TypeVar("S", bound=type[Searcher])


class _Registry(Mapping[str, type[Searcher]]):
    """name -> class; iterating lists the names, indexing imports the class."""

    def __getitem__(self, name: str) -> type[Searcher]:
        return load(name)

    def __iter__(self) -> Iterator[str]:
        return iter(names())

    def __len__(self) -> int:
        return len(names())

    def __contains__(self, name: object) -> bool:
        return name in ENTRY_POINTS or name in _loaded


#: Every registered name; `STRATEGIES[name]` imports and returns its class.
STRATEGIES: Mapping[str, type[Searcher]] = _Registry()


def names() -> list[str]:
    """The registered names, in registration order; imports nothing."""
    return list(dict.fromkeys([*ENTRY_POINTS, *_loaded]))


def install_hint(extra: str) -> str:
    """The pip command that installs the project's optional `extra`."""
    return f"pip install 'oscid[{extra}]'"


def missing_extra(name: str) -> str:
    """Why the strategy `name` cannot run here, in one line naming the pip extra, or "" when it can.

    Looks the extra's modules up without importing them, so it is cheap enough
    to ask before a benchmark starts.
    """
    extra = EXTRAS.get(name)
    if extra is None:
        return ""
    absent = [m for m in EXTRA_MODULES[extra] if importlib.util.find_spec(m) is None]
    if not absent:
        return ""
    return f"strategy {name!r} needs the extra {extra!r}: {install_hint(extra)} (missing: {', '.join(absent)})"


def load(name: str) -> type[Searcher]:
    """The class registered as `name`, importing its module on first use.

    Raises:
        ValueError: an unknown name.
        ImportError: the module needs an optional extra that is not installed.
    """
    if name in _loaded:
        return _loaded[name]
    if name not in ENTRY_POINTS:
        raise ValueError(f"unknown strategy {name!r}; choose one of {sorted(names())}")
    why = missing_extra(name)
    if why:
        raise ImportError(why)
    module, _, attr = ENTRY_POINTS[name].partition(":")
    cls = getattr(importlib.import_module(module), attr)
    if not (isinstance(cls, type) and issubclass(cls, Searcher)):
        raise TypeError(f"entry point {ENTRY_POINTS[name]!r} of {name!r} is not a Strategy or Identifier")
    cls.name = name
    _loaded[name] = cls
    return cls


def register(name: str) -> Callable[[S], S]:
    """Class decorator: make a strategy or identifier defined at run time available by `name`."""

    def wrap(cls: S) -> S:
        if name in STRATEGIES:
            raise ValueError(f"strategy {name!r} is registered twice")
        cls.name = name
        _loaded[name] = cls
        return cls

    return wrap


def make_strategy(name: str, **kwargs: Any) -> Searcher:
    """The strategy (or identifier) registered as `name`, built with `kwargs`.

    The standard keywords are `space` (an `osc_env.core.space.FactorSpace`),
    `low`, `high`, `budget` and `seed`; the rest are the class's own options.
    """
    cls = load(name)
    unknown = sorted(set(kwargs) - options_of(cls))
    if unknown:
        raise ValueError(f"unknown option(s) for strategy {name!r}: {unknown}")
    return cls(**kwargs)


def options_of(cls: type) -> set[str]:
    """The keyword options `cls(...)` takes: its `__init__`'s, and its bases' while they pass `**kwargs` on."""
    names: set[str] = set()
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters.values()
        names |= {p.name for p in params if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and p.name != "self"}
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            break
    for other in getattr(cls, "variants", tuple)():  # e.g. `ResponseFit` hands an arm's space to `ArmResponseFit`
        names |= options_of(other)
    return names
