"""The built-in search strategies; importing this package registers them.

| name        | what it does                                                          |
|-------------|-----------------------------------------------------------------------|
| `grid`      | coarse-to-fine grid, one factor line at a time (the paper's search)    |
| `bisection` | bisects each gravity factor's fall boundary, then scans Coriolis ones  |
| `cmaes`     | CMA-ES from the `cma` package, bounds handled by `cma`                 |
| `random`    | uniform random search in the box: the floor every strategy must beat  |
| `response-fit` | fits the closed-loop equations to the recorded readings (METHOD 9) |
| `response-fit-friction` | the same, also fitting unknown joint friction              |
| `secant`    | secant root-finding on the squared per-joint frequency, from standing  |
"""

from search.strategies.bisection import Bisection
from search.strategies.cmaes import CMAES
from search.strategies.grid import Grid
from search.strategies.random_search import RandomSearch
from search.strategies.response_fit import ResponseFit, ResponseFitFriction
from search.strategies.secant import Secant

__all__ = ["Bisection", "CMAES", "Grid", "RandomSearch", "ResponseFit", "ResponseFitFriction", "Secant"]
